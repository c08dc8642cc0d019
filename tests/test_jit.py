"""The compile cache (huxley_casadi.jit): compiling side by side, once, what is later loaded;
its lock, its directory, and the fallback without a C compiler."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import huxley_casadi as hc
from huxley_casadi import jit, simulation

from conftest import sinusoid_trial


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("HUXLEY_CASADI_NO_JIT", raising=False)
    if jit.compiler() is None:
        pytest.skip("no C compiler")
    return tmp_path / "cache"


def _no_compile(*a, **kw):
    raise AssertionError("compiled again: the cache was not used")


def test_compile_many_runs_the_compilers_side_by_side_and_once(cache, monkeypatch):
    x = ca.SX.sym("x", 3)
    f = ca.Function("hc_test_f", [x], [ca.sin(x) * x])
    g = ca.Function("hc_test_g", [x], [ca.exp(x).T @ x])
    real = jit._compile
    both_running = threading.Barrier(2, timeout=60)

    def side_by_side(*a, **kw):
        both_running.wait()          # breaks (and fails the test) if run one after the other
        real(*a, **kw)

    monkeypatch.setattr(jit, "_compile", side_by_side)
    recipes = [("f v1", lambda: f), ("g v1", lambda: g), ("f again", lambda: f)]
    assert sorted(jit.compile_many(recipes, jobs=2)) == ["hc_test_f", "hc_test_g"]
    assert len(list(cache.glob("hc_test_*.so"))) == 2
    monkeypatch.setattr(jit, "_compile", _no_compile)

    def not_built():
        raise AssertionError("a recorded recipe was built again")

    # recorded recipes are skipped without building; a new key with the same code is
    # built and finds its library
    assert jit.compile_many([("f v1", not_built), ("g v1", not_built)]) == []
    assert jit.compile_many([("f v2", lambda: f)]) == []
    v = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(np.asarray(jit.compiled(f)(v)).ravel(), np.sin(v) * v, rtol=1e-15)
    np.testing.assert_allclose(float(jit.compiled(g)(v)), np.exp(v) @ v, rtol=1e-15)
    # a record whose library was removed is compiled again
    for so in cache.glob("hc_test_g_*.so"):
        so.unlink()
    monkeypatch.setattr(jit, "_compile", real)
    assert jit.compile_many([("g v1", lambda: g)]) == ["hc_test_g"]


def test_compile_many_runs_one_compiler_at_a_time_when_memory_is_short(cache, monkeypatch):
    """Compilers whose estimated peaks do not fit the available memory run one by one."""
    x = ca.SX.sym("x", 2)
    funs = [ca.Function(f"hc_test_m{i}", [x], [x * (i + 1)]) for i in range(3)]
    real, running, most = jit._compile, [0], [0]
    lock = threading.Lock()

    def counted(*a, **kw):
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        try:
            time.sleep(0.5)
            real(*a, **kw)
        finally:
            with lock:
                running[0] -= 1

    monkeypatch.setattr(jit, "_compile", counted)
    monkeypatch.setattr(jit, "_available_memory", lambda: 1.0)     # 1 byte
    assert len(jit.compile_many([(f"m{i}", lambda f=f: f) for i, f in enumerate(funs)],
                                jobs=3)) == 3
    assert most[0] == 1
    for f in funs:
        np.testing.assert_allclose(np.asarray(jit.compiled(f)([1.0, 2.0])).ravel(),
                                   np.asarray(f([1.0, 2.0])).ravel())


def test_precompile_fills_the_cache_that_the_simulator_loads(cache, monkeypatch, animal1):
    """The steps compiled by simulation.precompile are the ones a Simulator with the same
    grid loads for its run and its sensitivities: nothing is compiled afterwards."""
    for c in (simulation._compiled_step, simulation._compiled_sens_step,
              simulation._trajectory, simulation._sens_trajectory):
        c.cache_clear()        # loaded functions of other tests' caches
    grid = dict(dxi=0.25)
    names = simulation.precompile([("f1", "kappa")], jobs=2, **grid)
    assert sorted(names) == ["radau_sens_step", "radau_step"]
    monkeypatch.setattr(jit, "_compile", _no_compile)
    with monkeypatch.context() as m:         # a second call builds nothing (recorded)
        m.setattr(simulation.simulator, "_sens_step", lambda *a: _no_compile())
        assert simulation.precompile([("f1", "kappa")], **grid) == []
    sim = hc.Simulator(sinusoid_trial(animal1, cycles=1, duration=0.1), **grid)
    assert np.all(np.isfinite(sim.run(animal1).force))
    force, dforce = sim.sensitivities(animal1, ("f1", "kappa"))
    assert dforce.shape == (force.size, 2) and np.all(np.isfinite(dforce))


def test_identification_compiles_the_steps_its_options_need(monkeypatch):
    """problems.procedure.compile_steps: the sensitivity groups of the procedure's stages,
    on the grids it will use (the joint fit's refinement grid first), nothing else."""
    from huxley_casadi.grid import DEFAULT_DXI
    from huxley_casadi.problems import dynamic, joint, procedure, static
    from huxley_casadi.problems.settings import IdentifySettings

    seen = []
    monkeypatch.setattr(procedure, "compile_many", lambda recipes, **kw: seen.append(
        [k for k, _ in recipes]) or [])
    base = dict(free_F_max=True, max_rounds=4, joint=False, joint_single_pass=False,
                samples_per_step=1)

    def compile_steps(**settings):
        return procedure.compile_steps(IdentifySettings(**{**base, **settings}))

    def groups(keys, dxi):
        return {k.split("d/d(")[1].split(")")[0] for k in keys
                if k.startswith("radau_sens_step") and f"Δξ {dxi!r} h" in k}

    def steps(keys, dxi):
        return [k for k in keys if k.startswith("radau_step") and f"Δξ {dxi!r} h" in k]

    def g(names):
        return ", ".join(names)

    compile_steps(max_rounds=1)
    assert groups(seen[-1], DEFAULT_DXI) == {g(dynamic.SENS_NAMES), g(static.SENS_NAMES)}
    assert len(steps(seen[-1], DEFAULT_DXI)) == 1 and len(seen[-1]) == 3
    compile_steps(max_rounds=4)
    assert groups(seen[-1], DEFAULT_DXI) == {g(dynamic.SENS_NAMES_F_MAX),
                                             g(dynamic.SENS_NAMES), g(static.SENS_NAMES)}
    compile_steps(max_rounds=4, joint=True)
    fine = joint.REFINED_DXI
    assert groups(seen[-1], fine) == {g(n) for n in joint.SENS_GROUPS}
    assert len(steps(seen[-1], fine)) == 1 and len(seen[-1]) == 7
    assert all(f"Δξ {fine!r} h" in k for k in seen[-1][:2])      # the longest compiles first
    compile_steps(max_rounds=4, joint=True, joint_dxi=None)
    assert len(seen[-1]) == 4 and not groups(seen[-1], fine)
    # stage 2 over several samples per step; stage 1 and the joint fit one per sample

    def kinds(keys):
        return {(k.split("d/d(")[1].split(")")[0], "2 samples per step" in k) for k in keys
                if k.startswith("radau_sens_step")}

    compile_steps(max_rounds=4, samples_per_step=2)
    assert kinds(seen[-1]) == {(g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
                               (g(static.SENS_NAMES), False)}
    assert len(steps(seen[-1], DEFAULT_DXI)) == 1 and len(seen[-1]) == 4
    compile_steps(max_rounds=4, joint=True, joint_dxi=None, samples_per_step=2)
    assert kinds(seen[-1]) == {(g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
                               (g(static.SENS_NAMES), False), (g(dynamic.SENS_NAMES), False)}
    # the joint fit in one pass on its own grid: no default-grid joint step of one sample
    compile_steps(max_rounds=4, joint=True, joint_dxi=0.0375, samples_per_step=2,
                  joint_single_pass=True)
    assert kinds(k for k in seen[-1] if f"Δξ {DEFAULT_DXI!r} h" in k) == {
        (g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
        (g(static.SENS_NAMES), False)}
    assert groups(seen[-1], 0.0375) == {g(n) for n in joint.SENS_GROUPS}
    # ... which needs the refined grid: without one, the default-grid pass and its step
    compile_steps(max_rounds=4, joint=True, joint_dxi=None, samples_per_step=2,
                  joint_single_pass=True)
    assert (g(dynamic.SENS_NAMES), False) in kinds(seen[-1])


def test_the_flags_follow_the_size_of_the_code(cache, monkeypatch):
    """Small generated C (the steps in loops) compiles with SMALL_CODE_FLAGS, larger C (the
    unrolled steps) with DEFAULT_FLAGS; given flags are used as they are, and the library
    is cached under its flags."""
    x = ca.SX.sym("x", 3)
    f = ca.Function("hc_test_flags", [x], [ca.sin(x) * x])
    seen = []
    real = jit._compile
    monkeypatch.setattr(jit, "_compile", lambda cc, flags, *a: (seen.append(flags), real(cc, flags, *a)))
    small = jit._Job(f)
    assert small.flags == jit.SMALL_CODE_FLAGS == jit.flags_for(small.code)
    assert jit.flags_for("x" * (jit.SMALL_CODE_BYTES + 1)) == jit.DEFAULT_FLAGS
    assert jit._Job(f, jit.DEFAULT_FLAGS).flags == jit.DEFAULT_FLAGS
    v = np.array([0.1, -0.2, 0.3])
    for flags in (None, jit.DEFAULT_FLAGS):
        np.testing.assert_allclose(np.asarray(jit.compiled(f, flags)(v)).ravel(), np.sin(v) * v,
                                   rtol=1e-15)
    assert seen == [jit.SMALL_CODE_FLAGS, jit.DEFAULT_FLAGS]
    assert len(list(cache.glob("hc_test_flags_*.so"))) == 2


# -- the lock, the directory, the fallback (no C compiler needed) ---------------------------
def _fake_compile(calls, delay=0.0):
    """A stand-in for jit._compile that writes the library file (no compiler runs)."""
    lock = threading.Lock()
    state = {"running": 0, "most": 0}

    def fake(cc, flags, code, name, key, so):
        with lock:
            state["running"] += 1
            state["most"] = max(state["most"], state["running"])
        try:
            time.sleep(delay)
            so.write_bytes(b"not a library")
            calls.append(name)
        finally:
            with lock:
                state["running"] -= 1
    return fake, state


def test_the_lock_lets_one_thread_compile_and_the_other_wait(tmp_path, monkeypatch):
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    f = ca.Function("hc_test_lock", [x], [x * 3])
    calls = []
    fake, state = _fake_compile(calls, delay=0.5)
    monkeypatch.setattr(jit, "_compile", fake)
    jobs = [jit._Job(f), jit._Job(f)]
    assert jobs[0].so == jobs[1].so and not jobs[0].so.exists()
    start = threading.Barrier(2, timeout=30)
    done = []

    def run(job):
        start.wait()
        done.append(job.ensure("cc-not-run"))

    threads = [threading.Thread(target=run, args=(j,)) for j in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert calls == ["hc_test_lock"] and state["most"] == 1
    assert sorted(done) == [False, True]         # one compiled, the other found its library


def test_the_lock_waits_for_another_process(tmp_path, monkeypatch):
    """A process holding the key's lock (as one compiling it does) is waited for, and the
    library it leaves is used instead of compiling it again."""
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    job = jit._Job(ca.Function("hc_test_lock_proc", [x], [x + 1]))
    holder = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from filelock import FileLock\n"
        "so = Path(sys.argv[1])\n"
        "with FileLock(str(so.with_suffix('.lock'))):\n"
        "    print('locked', flush=True)\n"
        "    time.sleep(1.5)\n"
        "    so.write_bytes(b'compiled elsewhere')\n")
    proc = subprocess.Popen([sys.executable, "-c", holder, str(job.so)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        calls = []
        monkeypatch.setattr(jit, "_compile", _fake_compile(calls)[0])
        t0 = time.perf_counter()
        assert job.ensure("cc-not-run") is False
        assert time.perf_counter() - t0 > 0.5      # it waited for the lock
        assert calls == [] and job.so.read_bytes() == b"compiled elsewhere"
    finally:
        proc.wait(30)
    assert proc.returncode == 0


def test_the_cache_directory(tmp_path, monkeypatch):
    """$HUXLEY_CASADI_CACHE when set; else the platform's user cache directory."""
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", str(tmp_path / "mine"))
    assert jit.cache_dir() == tmp_path / "mine" and (tmp_path / "mine").is_dir()
    asked = []

    def user_cache_dir(app, *a, **kw):
        asked.append(app)
        return str(tmp_path / "platform" / app)

    monkeypatch.setattr(jit.platformdirs, "user_cache_dir", user_cache_dir)
    monkeypatch.delenv("HUXLEY_CASADI_CACHE")
    assert jit.cache_dir() == tmp_path / "platform" / "huxley_casadi"
    assert asked == ["huxley_casadi"] and jit.cache_dir().is_dir()
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", "")          # empty: not set
    assert jit.cache_dir() == tmp_path / "platform" / "huxley_casadi"


def test_without_a_compiler_the_virtual_machine_runs_with_one_warning(tmp_path, monkeypatch):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("HUXLEY_CASADI_NO_JIT", raising=False)
    monkeypatch.setenv("HUXLEY_CASADI_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(jit, "_warned", False)
    monkeypatch.setattr(jit, "_compile", _no_compile)
    assert jit.compiler() is None
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))   # a $CC that cannot be run
    assert jit.compiler() is None
    x = ca.SX.sym("x", 2)
    funs = [ca.Function(f"hc_test_vm{i}", [x], [x * (i + 2)]) for i in range(3)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = [jit.compiled(f) for f in funs]
        assert jit.compile_many([("vm", lambda: funs[0])]) == []
        out.append(jit.compiled(funs[0], jit.DEFAULT_FLAGS))
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "no C compiler" in msgs[0] and "5×" in msgs[0]
    assert all(o is f for o, f in zip(out, funs + [funs[0]]))     # the functions themselves
    np.testing.assert_allclose(np.asarray(out[1]([1.0, 2.0])).ravel(), [3.0, 6.0])
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.so"))


def test_no_jit_falls_back_without_a_warning(monkeypatch):
    monkeypatch.setenv("HUXLEY_CASADI_NO_JIT", "1")
    monkeypatch.setattr(jit, "_warned", False)
    x = ca.SX.sym("x")
    f = ca.Function("hc_test_nojit", [x], [2 * x])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jit.compiled(f) is f


def test_the_package_imports_without_fcntl(tmp_path):
    """Windows has no fcntl: the compile cache must not need it."""
    code = ("import sys\n"
            "sys.modules['fcntl'] = None\n"           # import fcntl raises ImportError
            "import huxley_casadi.jit as jit\n"
            "from filelock import FileLock\n"
            "with FileLock(sys.argv[1]):\n"
            "    pass\n"
            "print('ok')\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "x.lock")],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "HUXLEY_CASADI_CACHE": str(tmp_path / "c")})
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    assert "fcntl" not in Path(jit.__file__).read_text()
