"""The compile cache (huxley_casadi.jit): compiling side by side, once, what is later loaded."""
from __future__ import annotations

import threading
import time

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
        m.setattr(simulation, "_sens_step", lambda *a: _no_compile())
        assert simulation.precompile([("f1", "kappa")], **grid) == []
    sim = hc.Simulator(sinusoid_trial(animal1, cycles=1, duration=0.1), **grid)
    assert np.all(np.isfinite(sim.run(animal1).force))
    force, dforce = sim.sensitivities(animal1, ("f1", "kappa"))
    assert dforce.shape == (force.size, 2) and np.all(np.isfinite(dforce))


def test_identification_compiles_the_steps_its_options_need(monkeypatch):
    """problems.dynamic.compile_steps: the sensitivity groups of the procedure's stages, on
    the grids it will use (the joint fit's refinement grid first), nothing else."""
    from huxley_casadi.grid import DEFAULT_DXI
    from problems import dynamic, joint, static

    seen = []
    monkeypatch.setattr(dynamic, "compile_many", lambda recipes, **kw: seen.append(
        [k for k, _ in recipes]) or [])

    def groups(keys, dxi):
        return {k.split("d/d(")[1].split(")")[0] for k in keys
                if k.startswith("radau_sens_step") and f"Δξ {dxi!r} h" in k}

    def steps(keys, dxi):
        return [k for k in keys if k.startswith("radau_step") and f"Δξ {dxi!r} h" in k]

    def g(names):
        return ", ".join(names)

    dynamic.compile_steps(max_rounds=1)
    assert groups(seen[-1], DEFAULT_DXI) == {g(dynamic.SENS_NAMES), g(static.SENS_NAMES)}
    assert len(steps(seen[-1], DEFAULT_DXI)) == 1 and len(seen[-1]) == 3
    dynamic.compile_steps(max_rounds=4)
    assert groups(seen[-1], DEFAULT_DXI) == {g(dynamic.SENS_NAMES_F_MAX),
                                             g(dynamic.SENS_NAMES), g(static.SENS_NAMES)}
    dynamic.compile_steps(max_rounds=4, joint=True)
    fine = joint.REFINED_DXI
    assert groups(seen[-1], fine) == {g(n) for n in joint.SENS_GROUPS}
    assert len(steps(seen[-1], fine)) == 1 and len(seen[-1]) == 7
    assert all(f"Δξ {fine!r} h" in k for k in seen[-1][:2])      # the longest compiles first
    dynamic.compile_steps(max_rounds=4, joint=True, joint_dxi=None)
    assert len(seen[-1]) == 4 and not groups(seen[-1], fine)
    # stage 2 over several samples per step; stage 1 and the joint fit one per sample

    def kinds(keys):
        return {(k.split("d/d(")[1].split(")")[0], "2 samples per step" in k) for k in keys
                if k.startswith("radau_sens_step")}

    dynamic.compile_steps(max_rounds=4, samples_per_step=2)
    assert kinds(seen[-1]) == {(g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
                               (g(static.SENS_NAMES), False)}
    assert len(steps(seen[-1], DEFAULT_DXI)) == 1 and len(seen[-1]) == 4
    dynamic.compile_steps(max_rounds=4, joint=True, joint_dxi=None, samples_per_step=2)
    assert kinds(seen[-1]) == {(g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
                               (g(static.SENS_NAMES), False), (g(dynamic.SENS_NAMES), False)}
    # the joint fit in one pass on its own grid: no default-grid joint step of one sample
    dynamic.compile_steps(max_rounds=4, joint=True, joint_dxi=0.0375, samples_per_step=2,
                          joint_single_pass=True)
    assert kinds(k for k in seen[-1] if f"Δξ {DEFAULT_DXI!r} h" in k) == {
        (g(dynamic.SENS_NAMES_F_MAX), True), (g(dynamic.SENS_NAMES), True),
        (g(static.SENS_NAMES), False)}
    assert groups(seen[-1], 0.0375) == {g(n) for n in joint.SENS_GROUPS}
    # ... which needs the refined grid: without one, the default-grid pass and its step
    dynamic.compile_steps(max_rounds=4, joint=True, joint_dxi=None, samples_per_step=2,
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
