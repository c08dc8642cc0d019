"""The progress bars on a terminal (tqdm): :class:`Console`, :func:`console`, :func:`wanted`."""
from __future__ import annotations

import contextlib
import sys
import tempfile
import threading
import time

from tqdm import tqdm

from .budget import Counter
from .reporters import _CURRENT, REFRESH, Board, Tracker, current


def wanted(quiet: bool, stream=None) -> bool:
    """Whether a command shows progress: not with ``--quiet``, and only when ``stream``
    (default stderr) is a terminal (redirected to a file it would fill it with redraws)."""
    stream = sys.stderr if stream is None else stream
    try:
        return not quiet and bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Bar(tqdm):
    """A tqdm bar whose text right of the bar is ours (``text``)."""

    text = ""

    @property
    def format_dict(self):
        d = super().format_dict
        d["text"] = self.text
        return d


_FORMAT = "{desc} {percentage:3.0f}%|{bar:20}| {text}"


class Console(Tracker):
    """Progress bars (tqdm) on ``stream`` (default stderr) while the block runs, for the
    work of this process (it is the :func:`current` reporter inside ``with``) and for
    boards of other processes' work (:meth:`board`). Lines written through :meth:`write`
    go above the bars."""

    shows = True

    def __init__(self, stream=None, *, refresh: float = REFRESH, clock=time.time):
        self._tmp = tempfile.TemporaryDirectory(prefix="huxley_progress_")
        super().__init__(lanes=self._tmp.name, clock=clock)
        self.stream = sys.stderr if stream is None else stream
        self.refresh = refresh
        self._views: list = []
        self._bars: dict = {}
        self._planned = False
        self._stop = threading.Event()
        self._thread = None
        self._token = None

    # -- what it shows -------------------------------------------------------------------
    def plan(self, name, stages):
        super().plan(name, stages)
        self._planned = True

    def board(self, title: str, files: dict, stages) -> Board:
        """Show the jobs whose :class:`FileTracker` files are ``files`` (name → path)."""
        b = Board(title, files, stages, clock=self.clock, owner=self)
        with self.lock:
            self._views.append(b)
        return b

    def counter(self, label, total):
        c = Counter(label, total, clock=self.clock, owner=self)
        with self.lock:
            self._views.append(c)
        return c

    def changed(self, structural):
        if structural and self._thread is not None:    # (a new stage or start: at once)
            with contextlib.suppress(OSError, ValueError):  # (a closed stream: no bars)
                self.render()

    def _counted(self, c):
        pass

    def _counter_closed(self, c):
        self._remove(c)

    def _remove(self, view) -> None:
        with self.lock:
            if view in self._views:
                self._views.remove(view)
        self.changed(True)

    def rows(self, now: float) -> list:
        rows = []
        if self._planned:
            b = self.snapshot()
            rows.append(("job", b.fraction, b.name, b.describe(now)))
        with self.lock:
            views = list(self._views)
        for v in views:
            if isinstance(v, Counter):
                rows.append((id(v), v.n / v.total if v.total else 1.0, v.label, v.describe(now)))
            else:
                rows += v.rows(now)
        return rows

    # -- drawing ---------------------------------------------------------------------------
    def render(self) -> None:
        """Redraw every bar (the display thread calls this every ``refresh`` seconds)."""
        with self.lock:
            rows = self.rows(self.clock())
            keys = {r[0] for r in rows}
            for key in [k for k in self._bars if k not in keys]:
                self._bars.pop(key).close()
            for key, frac, desc, text in rows:
                bar = self._bars.get(key)
                if bar is None:
                    bar = self._bars[key] = _Bar(total=1000, file=self.stream, leave=False,
                                                 bar_format=_FORMAT, dynamic_ncols=True,
                                                 mininterval=0, smoothing=0)
                bar.desc, bar.text = desc, text
                bar.n = int(round(1000 * min(1.0, max(0.0, frac))))
                bar.refresh()

    def write(self, text, file=None):
        if file is None or file is self.stream:
            with self.lock:
                tqdm.write(text, file=self.stream)
                with contextlib.suppress(AttributeError, ValueError):
                    self.stream.flush()
        else:
            super().write(text, file)

    def _loop(self) -> None:
        while not self._stop.wait(self.refresh):
            with contextlib.suppress(OSError, ValueError):  # (a closed stream: no bars)
                self.render()

    def __enter__(self):
        self._token = _CURRENT.set(self)
        self._thread = threading.Thread(target=self._loop, name="huxley-progress", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self.lock:
            for bar in self._bars.values():
                bar.close()
            self._bars.clear()
        if self._token is not None:
            _CURRENT.reset(self._token)
        self._tmp.cleanup()


@contextlib.contextmanager
def console(enabled: bool = True, stream=None):
    """A :class:`Console` when ``enabled``, else the current reporter (a command's
    ``with progress.console(progress.wanted(args.quiet)):``)."""
    if not enabled:
        yield current()
        return
    with Console(stream) as c:
        yield c
