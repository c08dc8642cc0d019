"""Compiled CasADi functions, cached on disk.

CasADi's own ``jit`` option recompiles in every process; a collocation step takes gcc a
few seconds and its sensitivity step tens of seconds, so we generate the C code once,
compile it into a cache directory keyed by a hash of the code and the flags, and load it
with ``casadi.external``. Compilation holds a lock per key and writes to a temporary name
that it renames (atomic), so parallel processes share the cache and compile once.

The cache directory is ``$HUXLEY_CASADI_CACHE`` or ``~/.cache/huxley_casadi``. Without a
C compiler the function is returned as it is (CasADi's virtual machine: correct, slower)
and a warning says so once.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

#: -O1 compiles these long straight-line functions several times faster than -O2/-O3 and
#: runs within a few percent of them (measured: scripts/benchmark_simulation.py).
DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")
_warned = False


def cache_dir() -> Path:
    d = Path(os.environ.get("HUXLEY_CASADI_CACHE", Path.home() / ".cache" / "huxley_casadi"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def compiled(fun: ca.Function, flags=DEFAULT_FLAGS) -> ca.Function:
    """``fun`` as a compiled external Function (same name, inputs and outputs)."""
    global _warned
    cc = compiler()
    if cc is None or os.environ.get("HUXLEY_CASADI_NO_JIT"):
        if not _warned and cc is None:
            warnings.warn("no C compiler found: CasADi functions run in the virtual machine "
                          "(slower)", RuntimeWarning, stacklevel=2)
            _warned = True
        return fun
    name = fun.name()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        cg.add(fun)
        src = Path(tmp) / f"{name}.c"
        cg.generate(str(Path(tmp)) + os.sep)
        code = src.read_text()
    key = hashlib.sha1((code + " ".join(flags) + ca.__version__).encode()).hexdigest()[:16]
    d = cache_dir()
    so = d / f"{name}_{key}.so"
    if not so.exists():
        # one compiler per key: parallel processes (multi-start workers) wait for it
        with open(d / f"{name}_{key}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not so.exists():
                _compile(cc, flags, code, name, key, so)
    return ca.external(name, str(so))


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
