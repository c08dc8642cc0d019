"""The benchmarks' trial: 1 s of a 0.5-mm, 2-Hz concentric sinusoid at 2 kHz with five
100-Hz pulses per cycle (docs/numerics.md, Speed). Imported by the benchmark scripts and
the scipy baseline, which run from this folder."""
from __future__ import annotations

import numpy as np

import huxley_casadi as hc


def bench_trial(p: hc.Parameters) -> hc.Trial:
    fs = 2000.0
    t = np.arange(2001) / fs
    l = p.l_mtc_opt + 0.5e-3 * np.cos(2 * np.pi * 2.0 * t)     # starts at the length maximum
    pulses = np.concatenate([c / 2.0 + np.arange(5) / 100.0 for c in range(2)])
    return hc.Trial(t=t, l_mtc=l, pulse_times=pulses, name="sin_0.50mm_2Hz_con_1s")


def main(argv=None) -> int:
    """Describe the benchmarks' trial (with virtual animal 1's parameters)."""
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    tr = bench_trial(hc.Parameters.virtual_animal(1))
    print(f"{tr.name}: {tr.t.size} samples over {tr.duration:g} s, {tr.pulse_times.size} pulses")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
