"""Compiled CasADi functions, cached on disk.

CasADi's own ``jit`` option recompiles in every process; a collocation step takes gcc a
few seconds and its sensitivity step tens of seconds, so we generate the C code once,
compile it (flags by the code's size: :func:`flags_for`) into a cache directory keyed by a
hash of the code and the flags, and load it
with ``casadi.external``. Compilation holds a lock per key (a :mod:`filelock` lock file,
on every platform) and writes to a temporary name that it renames (atomic), so parallel
processes share the cache and compile once.

The cache directory is ``$HUXLEY_CASADI_CACHE`` when it is set, else the user cache
directory of the platform (``platformdirs.user_cache_dir("huxley_casadi")``: on Linux
``~/.cache/huxley_casadi``). Without a C compiler the function is returned as it is
(CasADi's virtual machine: correct, about 5× slower) and one warning per process says so.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import casadi as ca
import platformdirs
from filelock import FileLock

#: -O1 compiles these long straight-line functions several times faster than -O2/-O3 and
#: runs within a few percent of them (measured: scripts/benchmark_simulation.py).
DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")
#: generated C up to this size compiles with :data:`SMALL_CODE_FLAGS` instead: the steps
#: in loops are 0.3–0.5 MB of C, which gcc -O3 compiles in 4.0 and 6.6 s (-O1: 2.5 and
#: 4.3 s), and the plain step runs 7–9 % faster (measured side by side twice; -O2 is no
#: faster than -O1). The unrolled steps are megabytes of straight-line code (the default
#: grid's plain step 1.9 MB)
SMALL_CODE_BYTES = 1_000_000
SMALL_CODE_FLAGS = ("-O3", "-fPIC", "-shared")


def flags_for(code: str, flags=None) -> tuple[str, ...]:
    """The compiler flags for generated C ``code``: ``flags`` if given, else by its size
    (:data:`SMALL_CODE_BYTES`)."""
    if flags is not None:
        return tuple(flags)
    return SMALL_CODE_FLAGS if len(code) <= SMALL_CODE_BYTES else DEFAULT_FLAGS


#: whether this process has warned that there is no C compiler (it warns once)
_warned = False
_warned_lock = threading.Lock()


def cache_dir() -> Path:
    """The cache directory (created): ``$HUXLEY_CASADI_CACHE`` if set, else the
    platform's user cache directory for huxley_casadi."""
    d = Path(os.environ.get("HUXLEY_CASADI_CACHE")
             or platformdirs.user_cache_dir("huxley_casadi"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else ``gcc`` or ``cc``, as found on the PATH (None:
    none that can be run)."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("gcc") or shutil.which("cc")


def _usable_compiler() -> str | None:
    """The compiler to use, None for CasADi's virtual machine (``$HUXLEY_CASADI_NO_JIT``
    set, or no compiler: then a warning, the first time in this process)."""
    global _warned
    if os.environ.get("HUXLEY_CASADI_NO_JIT"):
        return None
    cc = compiler()
    if cc is None:
        with _warned_lock:
            if not _warned:
                _warned = True
                warnings.warn("no C compiler found ($CC, gcc or cc): CasADi functions run in "
                              "its virtual machine (correct, about 5× slower)",
                              RuntimeWarning, stacklevel=3)
    return cc


def compiled(fun: ca.Function, flags=None) -> ca.Function:
    """``fun`` as a compiled external Function (same name, inputs and outputs); ``flags``
    the compiler's, by default chosen by the code's size (:func:`flags_for`). Without a
    compiler, ``fun`` itself (see :func:`_usable_compiler`)."""
    cc = _usable_compiler()
    if cc is None:
        return fun
    job = _Job(fun, flags)
    job.ensure(cc)
    return ca.external(job.name, str(job.so))


def compile_many(recipes, flags=None, jobs: int | None = None,
                 progress=None) -> list[str]:
    """Compile functions into the cache, up to ``jobs`` compilers at once (default: the
    number of CPUs), so that a later :func:`compiled` of each only loads it.

    gcc compiles one C file on one core, and a sensitivity step takes it minutes. Processes
    that need several steps would compile them one after the other (or wait on each other's
    lock, one core idle); compiled here side by side, the first use of a grid costs the
    longest compile instead of the sum.

    ``recipes``: ``(key, build)`` pairs; ``build()`` returns the CasADi Function and ``key``
    (a string, ``"label | details"``: progress shows the label) names what it builds.
    Building a step and generating its code takes seconds, so a recipe whose key is
    recorded in the cache (``recipes/``, written once its library is there) is skipped
    without building it. The key must therefore change with everything the code depends
    on; :func:`source_hash` covers this package's code. The library itself is still found
    by the hash of its generated code, so a stale record costs a compile, never a wrong
    function. Each function is built while the previous ones compile. ``progress(message)``
    is told of each compile, and of the time they took. Returns the names of the functions
    compiled here (not those found in the cache or compiled meanwhile by another process);
    none without a compiler."""
    cc = _usable_compiler()
    if cc is None:
        return []
    rec_dir = cache_dir() / "recipes"
    rec_dir.mkdir(exist_ok=True)

    def recorded(key):
        r = rec_dir / _digest(key, flags)
        return r.exists() and (cache_dir() / r.read_text().strip()).exists()

    t0 = time.perf_counter()
    budget = _MemoryBudget(_available_memory())
    jobs = max(1, jobs or os.cpu_count() or 1)
    compiled_now = []

    def run(job):
        if not job.so.exists():
            if progress:
                progress(f"compiling {job.recipe.split(' | ')[0]} ({len(job.code) / 1e6:.1f} "
                         f"MB of C; up to {jobs} compiler(s) at once, cached in {cache_dir()})")
            with budget(COMPILER_BYTES_PER_BYTE * len(job.code)):
                if job.ensure(cc):
                    compiled_now.append(job.name)
        _write_atomic(rec_dir / _digest(job.recipe, flags), job.so.name)

    # each function is built (seconds, here) while the previous ones compile; the threads
    # only wait for gcc (the GIL is released while a subprocess runs)
    seen, futures = set(), []
    with ThreadPoolExecutor(jobs) as pool:
        for key, build in recipes:
            if recorded(key):
                continue
            job = _Job(build(), flags)
            job.recipe = key
            if job.so in seen:                      # the same code once
                _write_atomic(rec_dir / _digest(key, flags), job.so.name)
                continue
            seen.add(job.so)
            futures.append(pool.submit(run, job))
        for f in futures:
            f.result()                              # a failed compile is raised here
    if compiled_now and progress:
        progress(f"compiled {len(compiled_now)} function(s) in {time.perf_counter() - t0:.0f} s")
    return compiled_now


#: gcc -O1's peak memory per byte of CasADi-generated C, an upper bound of what was measured
#: (3.3 GB for the 6.7 MB default-grid sensitivity step, 4.5 GB for the 9.7 MB split
#: fine-grid one, 0.5 GB for the 2.1 MB step): compilers run side by side only while their
#: estimates fit in the memory available
COMPILER_BYTES_PER_BYTE = 500


def _available_memory() -> float | None:
    """MemAvailable of /proc/meminfo [bytes] (None where there is none: no limit)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return 0.8 * float(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


class _MemoryBudget:
    """Admits compilers while the sum of their estimated peaks fits ``total`` bytes; one
    compiler is always admitted (a single large one runs alone)."""

    def __init__(self, total: float | None):
        self.total, self.used, self.running = total, 0.0, 0
        self.cond = threading.Condition()

    @contextmanager
    def __call__(self, need: float):
        with self.cond:
            while (self.total is not None and self.running
                   and self.used + need > self.total):
                self.cond.wait()
            self.used += need
            self.running += 1
        try:
            yield
        finally:
            with self.cond:
                self.used -= need
                self.running -= 1
                self.cond.notify_all()


def source_hash() -> str:
    """A hash of this package's Python sources: a recipe key that includes it changes
    whenever the code that builds the functions might have."""
    h = hashlib.sha1()
    for f in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _digest(key: str, flags) -> str:
    fl = "by code size" if flags is None else " ".join(flags)
    return hashlib.sha1(f"{key} | {fl} | {ca.__version__}".encode()).hexdigest()[:20]


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class _Job:
    """One function's generated C code and its place in the cache."""

    def __init__(self, fun: ca.Function, flags=None):
        self.name = fun.name()
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{self.name}.c", {"with_header": False})
            cg.add(fun)
            cg.generate(str(Path(tmp)) + os.sep)
            self.code = (Path(tmp) / f"{self.name}.c").read_text()
        self.flags = flags_for(self.code, flags)
        self.key = hashlib.sha1((self.code + " ".join(self.flags) + ca.__version__).encode()
                                ).hexdigest()[:16]
        self.so = cache_dir() / f"{self.name}_{self.key}.so"

    def ensure(self, cc: str) -> bool:
        """The library in the cache, compiled here unless it is there (or being compiled
        by another process, which is waited for). Whether it was compiled here."""
        if self.so.exists():
            return False
        # one compiler per key: parallel processes (multi-start workers) wait for it
        with FileLock(str(self.so.with_suffix(".lock"))):
            if self.so.exists():
                return False
            _compile(cc, self.flags, self.code, self.name, self.key, self.so)
            return True


def longest_function(code: str) -> int:
    """Lines of the longest function in CasADi-generated C ``code``: what the compiler's
    time and memory follow (see collocation.SENS_FUSE_POINTS)."""
    longest, start = 0, None
    for i, line in enumerate(code.splitlines() + ["static int casadi_f"]):
        if line.startswith("static int casadi_f"):
            if start is not None:
                longest = max(longest, i - start)
            start = i
    return longest


def _compile(cc, flags, code: str, name: str, key: str, so: Path) -> None:
    d = so.parent
    c_file = d / f"{name}_{key}.{os.getpid()}.c"
    tmp_so = d / f"{name}_{key}.{os.getpid()}.so.tmp"
    c_file.write_text(code)
    try:
        subprocess.run([cc, *flags, str(c_file), "-o", str(tmp_so), "-lm"], check=True,
                       capture_output=True, text=True)
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"compiling {name} failed: {e.stderr.strip()[:500]}") from None
    finally:
        c_file.unlink(missing_ok=True)
    os.replace(tmp_so, so)
