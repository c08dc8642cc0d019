"""Shared trial factories for the tests (2 kHz sampling as in docs/experiment.md)."""
from __future__ import annotations

import os

import numpy as np
import pytest

import huxley_casadi as hc

FS = 2000.0


def sinusoid_trial(params: hc.Parameters, amplitude=0.5e-3, frequency=2.0, n_pulses=5,
                   phase="con", cycles=2, name=None, duration=None, blebbistatin=False):
    """Sinusoid about l_MTC,opt starting at the length maximum (con) or minimum (ecc)."""
    T = cycles / frequency if duration is None else duration
    t = np.arange(int(round(T * FS)) + 1) / FS
    s = 1.0 if phase == "con" else -1.0
    l = params.l_mtc_opt + s * amplitude * np.cos(2 * np.pi * frequency * t)
    pulses = np.concatenate([c / frequency + np.arange(n_pulses) / 100.0
                             for c in range(int(np.ceil(T * frequency)))])
    pulses = np.round(pulses[pulses <= t[-1]] * FS) / FS
    return hc.Trial(t=t, l_mtc=l, pulse_times=pulses, kind="sinusoid",
                    name=name or f"sin_{amplitude * 1e3:.2f}mm_{frequency:g}Hz_{phase}",
                    blebbistatin=blebbistatin)


def isometric_trial(params: hc.Parameters, offset=0.0, rate=100.0, train=0.3, rest=0.1,
                    after=0.2, name=None, pulse_width=None):
    T = rest + train + after
    t = np.arange(int(round(T * FS)) + 1) / FS
    l = np.full_like(t, params.l_mtc_opt + offset)
    n = int(round(train * rate))
    pulses = np.round((rest + np.arange(n) / rate) * FS) / FS
    return hc.Trial(t=t, l_mtc=l, pulse_times=pulses, kind="force_length",
                    name=name or f"iso_{offset * 1e3:+.2f}mm_{rate:g}Hz")


#: the grid of the tests that need a sensitivity step of their own (not the default grid's
#: two of the fits): gcc -O1 compiles a 7-parameter step on this 66-point window in ≈ 1.5
#: min, on the default 131-point one in ≈ 6 min (measured on a cold cache)
COARSE_DXI = 0.1


@pytest.fixture(scope="session", autouse=True)
def _compiled_steps():
    """On a cold compile cache (a new machine, CI): the steps that the tests load, compiled
    side by side once at the start (gcc takes minutes for each sensitivity step, and the
    suite would otherwise wait for them one after another): the default grid's of the
    static and dynamic fits, and the free-F_max one on :data:`COARSE_DXI`. A warm cache
    costs nothing here (the recipes are recorded). Under pytest-xdist only the first
    worker compiles them here; the others start on their tests, and a step still being
    compiled is waited for (one compiler per step: the cache's locks)."""
    if os.environ.get("PYTEST_XDIST_WORKER", "gw0") != "gw0":
        return
    from huxley_casadi.jit import compile_many
    from huxley_casadi.simulation import step_recipes
    from huxley_casadi.problems import dynamic, static

    compile_many(step_recipes((dynamic.SENS_NAMES, static.SENS_NAMES))
                 + step_recipes((dynamic.SENS_NAMES_F_MAX,), COARSE_DXI))


@pytest.fixture(scope="session")
def animal1():
    return hc.Parameters.virtual_animal(1)
