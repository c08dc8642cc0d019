"""What the library calls (:class:`Reporter`, :func:`current`), and how the events of
worker processes reach the parent: snapshot files (:class:`FileTracker`, :class:`Lane`,
read by :func:`read_snapshot` and a :class:`Board`); see :mod:`huxley_casadi.progress`."""
from __future__ import annotations

import contextlib
import contextvars
import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

from .budget import Budget, Counter, combine, hms

#: seconds between two redraws of the console, and between two snapshot writes of
#: iteration counts (a new stage, start or state is written at once)
REFRESH = 0.5


class Reporter:
    """The events of the long workflows; this one does nothing but print :meth:`write`'s
    lines (the library's default, see the package docstring)."""

    #: whether it draws on a terminal (a :class:`Console`)
    shows = False

    def plan(self, name: str, stages) -> None:
        """A job ``name`` (an animal) begins, with its planned ``(label, starts, max_iter)``."""

    def stage(self, label: str, starts: int, max_iter: int, finished: int = 0) -> None:
        """A fit of ``starts`` starts of at most ``max_iter`` iterations begins."""

    def start(self, index: int) -> None:
        """Start ``index`` (from 0) begins in this process."""

    def iteration(self, k: int) -> None:
        """The running start did ``k`` iterations."""

    def start_done(self, index: int) -> None:
        """Start ``index`` finished (here or in a worker process)."""

    def phase(self, label: str) -> None:
        """Work without iterations (compiling, model checks, energetics) begins."""

    def complete(self, preloaded: bool = False) -> None:
        """The stages with iterations are over (see :meth:`Budget.complete`)."""

    def finish(self, state: str = "done") -> None:
        """The job is over."""

    def lane(self, index: int):
        """What a worker process running start ``index`` reports through (picklable), or
        None when nobody listens."""
        return None

    def counter(self, label: str, total: int) -> Counter:
        """A :class:`Counter` to advance (a context manager)."""
        return Counter(label, total)

    def board(self, title: str, files: dict, stages) -> "Board":
        """A :class:`Board` of jobs in other processes (shown by a :class:`Console`)."""
        return Board(title, files, stages)

    def write(self, text: str, file=None) -> None:
        """A line of text to ``file`` (default stderr), above any progress bars."""
        print(text, file=sys.stderr if file is None else file, flush=True)

    def write_once(self, text: str, file=None) -> None:
        """:meth:`write`, once per process for the same text (a Dask dashboard link)."""
        if text not in _WRITTEN:
            _WRITTEN.add(text)
            self.write(text, file)


_WRITTEN: set = set()
_CURRENT: contextvars.ContextVar = contextvars.ContextVar("huxley_casadi_progress",
                                                          default=Reporter())


def current() -> Reporter:
    """The reporter the library reports to (a silent :class:`Reporter` by default)."""
    return _CURRENT.get()


@contextlib.contextmanager
def using(reporter: Reporter | None):
    """Report to ``reporter`` inside the block (None: leave the current one)."""
    if reporter is None:
        yield current()
        return
    token = _CURRENT.set(reporter)
    try:
        yield reporter
    finally:
        _CURRENT.reset(token)


def _write_json(path: Path, d: dict) -> None:
    """``d`` to ``path`` through a temporary file and a rename (a reader sees a whole file)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.part")
    try:
        tmp.write_text(json.dumps(d))
        os.replace(tmp, path)
    except OSError:                     # (progress is never worth failing the work)
        with contextlib.suppress(OSError):
            tmp.unlink()


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


class _Throttle:
    """Calls ``write()`` at once for a structural change, otherwise at most every
    :data:`REFRESH` seconds; a call held back is made when the interval ends (a timer), so
    that the last count reaches the file even when the next event is long in coming."""

    def __init__(self, write):
        self.write, self.last, self.timer, self.lock = write, 0.0, None, threading.Lock()

    def __call__(self, structural: bool) -> None:
        with self.lock:
            now = time.time()
            due = structural or now - self.last >= REFRESH
            if due:
                self.last = now
                if self.timer is not None:
                    self.timer.cancel()
                    self.timer = None
            elif self.timer is None:
                self.timer = threading.Timer(REFRESH - (now - self.last), self._flush)
                self.timer.daemon = True
                self.timer.start()
        if due:
            self.write()

    def _flush(self) -> None:
        with self.lock:
            self.timer, self.last = None, time.time()
        self.write()


class Lane(Reporter):
    """The reporter of a worker process running one start: its iteration count, to the
    file ``directory/start<index>.json`` with the stage's ``token`` (so that the parent
    takes no count of an earlier stage's start of the same index)."""

    def __init__(self, directory, index: int, token: int):
        self.directory, self.index, self.token = str(directory), int(index), int(token)
        self.k, self._throttle = 0, None        # (made in the worker: a lock does not pickle)

    def iteration(self, k: int) -> None:
        self.k = int(k)
        if self._throttle is None:
            self._throttle = _Throttle(self._write)
        self._throttle(k <= 1)

    def _write(self) -> None:
        _write_json(Path(self.directory) / f"start{self.index}.json",
                    dict(start=self.index, iteration=self.k, token=self.token))


def merge_lanes(b: Budget, directory) -> None:
    """The iteration counts of ``b``'s current stage's starts running in worker processes
    (their :class:`Lane` files in ``directory``), into ``b.running``."""
    if directory is None or b.current is None or not os.path.isdir(directory):
        return
    for p in Path(directory).glob("start*.json"):
        d = _read_json(p)
        if isinstance(d, dict) and d.get("token") == b.index and \
                d.get("start") is not None and int(d["start"]) not in b.done_starts:
            b.running[int(d["start"])] = max(int(d.get("iteration", 0)),
                                             b.running.get(int(d["start"]), 0))


class Tracker(Reporter):
    """A reporter that keeps one job's :class:`Budget` (thread-safe: the console reads it
    from its own thread), with a folder ``lanes`` for the starts' worker processes."""

    def __init__(self, name: str = "", stages=(), *, lanes=None, clock=time.time):
        self.clock, self.lock = clock, threading.RLock()
        self.budget = Budget(name, stages, clock=clock)
        self.lanes = None if lanes is None else str(lanes)

    def plan(self, name, stages):
        with self.lock:
            self.budget = Budget(name, stages, clock=self.clock)
        self.changed(True)

    def stage(self, label, starts, max_iter, finished=0):
        with self.lock:
            self.budget.stage(label, starts, max_iter, finished)
        self.changed(True)

    def start(self, index):
        with self.lock:
            self.budget.start(index)
        self.changed(True)

    def iteration(self, k):
        with self.lock:
            self.budget.iteration(k)
        self.changed(False)

    def start_done(self, index):
        with self.lock:
            self.budget.start_done(index)
        self.changed(True)

    def phase(self, label):
        with self.lock:
            self.budget.note = label
        self.changed(True)

    def complete(self, preloaded=False):
        with self.lock:
            self.budget.complete(preloaded)
        self.changed(True)

    def finish(self, state="done"):
        with self.lock:
            self.budget.finish(state)
        self.changed(True)

    def lane(self, index):
        if self.lanes is None:
            return None
        os.makedirs(self.lanes, exist_ok=True)
        return Lane(self.lanes, index, self.budget.index)

    def counter(self, label, total):
        c = Counter(label, total, clock=self.clock, owner=self)
        self._counted(c)
        return c

    def _counted(self, c: Counter) -> None:
        self.phase(" · ".join(p for p in (f"{c.label} {c.n}/{c.total}", c.note) if p))

    def _counter_closed(self, c: Counter) -> None:
        pass

    def changed(self, structural: bool) -> None:
        """Called after every event (``structural``: not just an iteration count)."""

    def snapshot(self) -> Budget:
        """A copy of the budget with the lanes' counts merged in."""
        with self.lock:
            b = Budget.from_dict(self.budget.to_dict(), clock=self.clock)
        merge_lanes(b, self.lanes)
        return b


class FileTracker(Tracker):
    """A :class:`Tracker` that also keeps its state in the snapshot file ``path`` (the
    study's ``logs/animal_K.progress.json``), for a parent in another process; its
    starts' lanes are in ``<path stem>.lanes/``."""

    def __init__(self, path, name: str = "", stages=(), *, clock=time.time):
        path = Path(path)
        stem = path.name[:-len(".progress.json")] if path.name.endswith(".progress.json") \
            else path.stem
        super().__init__(name, stages, lanes=path.with_name(stem + ".lanes"), clock=clock)
        self.path, self._throttle = path, _Throttle(self._write)
        self.changed(True)

    def changed(self, structural):
        self._throttle(structural)
        if self.budget.finished and self.lanes is not None:    # (its starts' counts are over)
            shutil.rmtree(self.lanes, ignore_errors=True)

    def _write(self) -> None:
        with self.lock:
            d = self.budget.to_dict()
        d["lanes"] = self.lanes
        _write_json(self.path, d)


def read_snapshot(path, *, clock=time.time) -> Budget | None:
    """The :class:`Budget` of a :class:`FileTracker`'s file (with its lanes), or None."""
    d = _read_json(path)
    if not isinstance(d, dict):
        return None
    b = Budget.from_dict(d, clock=clock)
    merge_lanes(b, d.get("lanes"))
    return b


class Board:
    """The study's view: jobs (animals) in other processes, each a snapshot file, with
    their planned stages for those not begun; :meth:`ended` records what the parent
    learns from a task's result (a worker that died wrote no final state)."""

    def __init__(self, title: str, files: dict, stages, *, clock=time.time, owner=None):
        self.title, self.files, self.stages = title, dict(files), list(stages)
        self.clock, self.started, self.owner = clock, clock(), owner
        self.ended_as: dict = {}
        for p in self.files.values():           # an earlier run's state is not this one's
            with contextlib.suppress(OSError):
                Path(p).unlink()

    def ended(self, name, state: str = "done") -> None:
        self.ended_as[str(name)] = state

    def budgets(self) -> dict:
        out = {}
        for name, path in self.files.items():
            b = read_snapshot(path, clock=self.clock)
            if b is None:
                b = Budget(str(name), self.stages, clock=self.clock)
                b.state = "waiting"
            if str(name) in self.ended_as and not b.finished:
                b.finish(self.ended_as[str(name)])
            out[str(name)] = b
        return out

    def rows(self, now: float) -> list:
        bs = self.budgets()
        frac, left = combine(bs.values(), self.started, now)
        done = sum(b.finished for b in bs.values())
        running = [(k, b) for k, b in bs.items() if b.state == "running"]
        rows = [("board", frac, self.title,
                 f"animals {done}/{len(bs)} done, {len(running)} running · "
                 f"{hms(now - self.started)} elapsed, ≈{hms(left)} left (estimate)")]
        rows += [(f"animal {k}", b.fraction, f"  animal {k}", b.describe(now)) for k, b in running]
        return rows

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.owner is not None:
            self.owner._remove(self)
