"""The arithmetic of progress: a job's stages and their iteration budget (:class:`Budget`),
jobs side by side (:func:`combine`), a plain count (:class:`Counter`); the formula is the
package docstring's (:mod:`huxley_casadi.progress`). Every clock is injectable (seconds)."""
from __future__ import annotations

import time


def hms(seconds) -> str:
    """``m:ss`` or ``h:mm:ss``; ``?`` for an unknown time."""
    if seconds is None:
        return "?"
    m, s = divmod(int(round(max(0.0, seconds))), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


#: the largest fraction shown for work not finished (its iterations may all be spent
#: while the stages without iterations still run)
UNFINISHED = 0.99


class Budget:
    """The stages of one job (an animal) with their budgets, and how much of it is used.

    ``stages``: the planned ``(label, starts, max_iter)``; the stages that run replace the
    planned ones in order (:meth:`stage`), so a plan that differs from what runs corrects
    itself. ``clock``: seconds (default :func:`time.time`, comparable across processes).
    """

    def __init__(self, name: str = "", stages=(), *, clock=time.time):
        self.clock = clock
        self.name = name
        self.stages = [[str(a), int(b), int(c)] for a, b, c in stages]
        self.index = -1                 # the running stage (len(stages): all done)
        self.starts_done = 0            # finished starts of the running stage
        self.running: dict[int, int] = {}   # start index → iterations done
        self.preloaded = 0              # units credited without work in this run
        self.done_starts: set = set()   # starts of the running stage finished in this run
        self.started = clock()
        self.working = None             # when the first stage began (the rate's clock)
        self.state = "running"          # waiting (not begun), running, done, failed, …
        self.note = ""                  # a stage without iterations ("checks")

    @property
    def finished(self) -> bool:
        return self.state not in ("waiting", "running")

    @staticmethod
    def units(stage) -> int:
        return max(0, int(stage[1]) * int(stage[2]))

    @property
    def total(self) -> int:
        return sum(map(self.units, self.stages))

    @property
    def used(self) -> int:
        if self.finished or self.index >= len(self.stages):
            return self.total
        if self.index < 0:
            return 0
        label, starts, m = self.stages[self.index]
        closed = sum(map(self.units, self.stages[:self.index]))
        part = min(self.starts_done, starts) * m + sum(min(k, m) for k in self.running.values())
        return min(self.total, closed + min(part, starts * m))

    def elapsed(self, now: float | None = None) -> float:
        return (self.clock() if now is None else now) - self.started

    def remaining(self, now: float | None = None) -> float | None:
        """Seconds left (0 when finished), by the package docstring's formula with the
        time since the first stage began (loading and compiling before it are not the
        iterations' rate); None before any work counted."""
        if self.finished:
            return 0.0
        work = self.used - self.preloaded
        if work <= 0 or self.used >= self.total or self.working is None:
            return None                 # (no iterations done, or none left to go by)
        now = self.clock() if now is None else now
        return (self.total - self.used) * (now - self.working) / work

    @property
    def fraction(self) -> float:
        t = self.total
        return 1.0 if self.finished else min(UNFINISHED, self.used / t if t else 0.0)

    @property
    def current(self):
        """The running stage ``[label, starts, max_iter]`` (None between stages)."""
        return self.stages[self.index] if 0 <= self.index < len(self.stages) else None

    # -- the events --------------------------------------------------------------------
    def stage(self, label: str, starts: int, max_iter: int, finished: int = 0) -> None:
        """A stage begins, with ``finished`` of its starts already done (a checkpoint)."""
        i = max(0, self.index + 1)
        new = [str(label), int(starts), int(max_iter or 0)]
        if i < len(self.stages):
            self.stages[i] = new
        else:
            self.stages.append(new)
        self.index, self.starts_done, self.running, self.note = i, int(finished), {}, ""
        self.done_starts = set()
        self.preloaded += int(finished) * new[2]
        if self.working is None:
            self.working = self.clock()

    def start(self, index: int) -> None:
        self.running[int(index)] = 0

    def iteration(self, k: int, index: int | None = None) -> None:
        """Start ``index`` (default: the one running, the last begun) did ``k`` iterations."""
        if index is None:
            index = next(reversed(self.running), 0) if self.running else 0
        self.running[int(index)] = max(int(k), self.running.get(int(index), 0))

    def start_done(self, index: int) -> None:
        self.running.pop(int(index), None)
        self.done_starts.add(int(index))
        self.starts_done += 1

    def complete(self, preloaded: bool = False) -> None:
        """The stages with iterations are over (those left were not needed); with
        ``preloaded``, they were done before this run (a skipped identification)."""
        if preloaded:
            self.preloaded += self.total - self.used
        self.index, self.running = len(self.stages), {}

    def finish(self, state: str = "done") -> None:
        self.complete()
        self.state = state

    # -- snapshots -----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return dict(name=self.name, stages=self.stages, index=self.index,
                    starts_done=self.starts_done, done_starts=sorted(self.done_starts),
                    running={str(k): v for k, v in self.running.items()},
                    preloaded=self.preloaded, started=self.started, working=self.working,
                    state=self.state,
                    note=self.note, updated=self.clock())

    @classmethod
    def from_dict(cls, d: dict, *, clock=time.time) -> "Budget":
        b = cls(d.get("name", ""), d.get("stages", ()), clock=clock)
        b.index, b.starts_done = int(d.get("index", -1)), int(d.get("starts_done", 0))
        b.running = {int(k): int(v) for k, v in (d.get("running") or {}).items()}
        b.done_starts = {int(k) for k in d.get("done_starts", ())}
        b.preloaded, b.started = int(d.get("preloaded", 0)), float(d.get("started", b.started))
        b.working = d.get("working")
        b.state, b.note = d.get("state", "running"), d.get("note", "")
        return b

    def describe(self, now: float | None = None) -> str:
        """One line: the stage, its start and iterations, elapsed and remaining time."""
        parts = []
        cur = self.current
        if self.note:
            parts.append(self.note)
        elif cur is not None:
            label, starts, m = cur
            if self.name and label.startswith(self.name + " "):
                label = label[len(self.name) + 1:]
            parts.append(f"{label} (stage {self.index + 1}/{len(self.stages)})")
            if self.running:
                parts += [f"start {i + 1}/{starts} it {k}/{m}"
                          for i, k in sorted(self.running.items())]
            else:
                parts.append(f"starts {self.starts_done}/{starts}")
        elif self.finished:
            parts.append(self.state)
        else:
            parts.append("starting" if self.index < 0 else "finishing")
        left = self.remaining(now)
        parts.append(f"{hms(self.elapsed(now))} elapsed" + (
            "" if self.finished else f", ≈{hms(left)} left"))
        return " · ".join(parts)


def combine(budgets, started: float, now: float) -> tuple[float, float | None]:
    """The fraction done and the seconds left of jobs run side by side since ``started``
    (the study's animals). The seconds left are the larger of two estimates: the package
    docstring's formula over their summed budgets (while iterations are left), and the
    jobs' throughput, ``elapsed × (jobs left) / (jobs finished)`` (once one finished: it
    includes the stages without iterations); None while neither is known."""
    budgets = list(budgets)
    n, n_done = len(budgets), sum(b.finished for b in budgets)
    if n_done == n:
        return 1.0, 0.0
    total = sum(b.total for b in budgets)
    used = sum(b.used for b in budgets)
    work = used - sum(b.preloaded for b in budgets)
    elapsed = now - started
    estimates = []
    if used < total and work > 0:
        estimates.append((total - used) * elapsed / work)
    if n_done:
        estimates.append((n - n_done) * elapsed / n_done)
    frac = used / total if total else n_done / n
    return min(frac, UNFINISHED), (max(estimates) if estimates else None)


class Counter:
    """``n`` of ``total`` things done (the pairs of a cross-validation), since ``started``."""

    def __init__(self, label: str, total: int, *, clock=time.time, owner=None):
        self.label, self.total, self.n, self.clock = label, int(total), 0, clock
        self.started, self.note, self.owner = clock(), "", owner

    def advance(self, n: int = 1, note: str = "") -> None:
        self.n = min(self.total, self.n + n)
        self.note = note or self.note
        if self.owner is not None:
            self.owner._counted(self)

    def remaining(self, now: float | None = None) -> float | None:
        now = self.clock() if now is None else now
        if self.n >= self.total:
            return 0.0
        return None if self.n <= 0 else (self.total - self.n) * (now - self.started) / self.n

    def describe(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        return " · ".join(p for p in (f"{self.n}/{self.total}", self.note,
                                      f"{hms(now - self.started)} elapsed, "
                                      f"≈{hms(self.remaining(now))} left") if p)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.owner is not None:
            self.owner._counter_closed(self)
