"""Console progress with elapsed and remaining time for the long workflows.

The identification of an animal is a sequence of stages (static, dynamic, joint; docs/model.md
§8), each a fit from a number of starts, each start at most ``max_iter`` solver iterations.
That product is the **budget** of a stage (:class:`Budget`): the work the stage can take at
most. Progress is measured in budget units: a running start counts its iterations, a
finished start its whole budget (the iterations it did not need are not spent), a stage
the procedure did not need (the alternation stopped early) its whole budget too. The
remaining time is an estimate, and the display says so (``≈``):

    remaining = (budget − used) × elapsed / (used − preloaded)

``preloaded`` is what was credited without work in this run (starts from a checkpoint,
animals already finished), so that a resumed run does not count them as done in no time.
Before the first start finishes the estimate assumes every start takes all its iterations
(so it starts high); it falls as starts stop early. Stages without iterations (compiling,
model checks, energetics) take time but no budget: they slow the measured rate, and once
a job's iterations are spent its bar stops at 99 % with no estimate. For jobs side by side
(the study's animals, :func:`combine`) the estimate is the larger of that formula over
their summed budgets and their throughput, ``elapsed × (jobs left) / (jobs finished)``,
which counts the stages without iterations once a job has finished.

What the library calls are the methods of a **reporter** (:class:`Reporter`), the one of
:func:`current`. By default that is a :class:`Reporter` that does nothing: from Python the
library stays silent unless asked, so that a script, a notebook or a pipeline whose stderr
is a log file gets no terminal control characters; a :class:`Console` (``with
progress.Console(): hc.identify(...)``) asks. The command line opens a Console unless
``--quiet`` or stderr is not a terminal (:func:`wanted`).

Across processes (starts in worker processes, a study's animals in local processes or on
Dask workers) the events travel through small JSON **snapshot files**, written atomically
by the worker and read by the parent's display every :data:`REFRESH` seconds: a
:class:`FileTracker` writes one animal's state (the study: ``DIR/logs/animal_K.progress.json``
beside its log, on the file system the Dask workers already share), a :class:`Lane` one
start's iteration count (in the tracker's ``.lanes`` folder). A file outlives its writer:
a dead worker leaves its last state, and the parent, told by the task's result, marks the
animal finished; a resumed run rewrites it from the start.

This package is the bottom layer of the import contract: it imports tqdm and the standard
library only.
"""
from .budget import Budget, Counter, combine, hms
from .console import Console, console, wanted
from .reporters import (REFRESH, Board, FileTracker, Lane, Reporter, Tracker, current,
                        merge_lanes, read_snapshot, using)

__all__ = ["REFRESH", "Board", "Budget", "Console", "Counter", "FileTracker", "Lane",
           "Reporter", "Tracker", "combine", "console", "current", "hms", "merge_lanes",
           "read_snapshot", "using", "wanted"]
