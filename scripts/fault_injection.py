#!/usr/bin/env python
"""Fault injection: kill a study at random moments and check that the rerun finishes with
the numbers of a clean run.

    python scripts/fault_injection.py [--data FILE] [--kills N] [--seed S] [--out DIR]
        [--timeout SECONDS] [-- STUDY OPTIONS...]

First a clean run of ``huxley-casadi study`` (with the study options after ``--``;
default: a one-round, one-start study of the recording's first two animals) gives the
reference. Then, ``--kills`` times, a fresh study directory: the study is started, killed
with SIGKILL (the parent alone: its workers must not outlive it) after a seeded random
fraction of the clean run's wall time, rerun to completion, and its results are compared
with the reference: every number of ``identification/animal_K.json`` (static, dynamic,
rmse_rel, fim), of ``energetics/energetics_K.json`` (the costs and their standard errors)
and the cross-validation matrix, bit for bit. Also checked: no worker process of the
killed run is alive 10 s after the kill.

Prints one line per kill and exits 0 when every rerun matched, 1 otherwise.
Default data: a small subset of ``data/virtual_lab.h5`` written to ``DIR/data.h5``.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the study of the default check: small enough to take well under a minute
DEFAULT_STUDY = ["--starts", "1", "--static-starts", "1", "--max-rounds", "1",
                 "--samples-per-step", "1", "--workers", "2", "--quiet"]
#: trials of the default subset (per animal; the shipped file's names)
SUBSET = ("fl_-0.50mm", "fl_0.00mm", "fl_+0.50mm", "ff_100Hz", "sin_0.10mm_4Hz_con",
          "met_0.25mm_2Hz_con", "met_0.50mm_2Hz_con", "met_0.25mm_3Hz_con",
          "met_bleb_0.25mm_2Hz_con")


def write_subset(src: Path, dest: Path, animals=(1, 2), names=SUBSET) -> Path:
    """``names`` of ``animals`` of the recording ``src``, with its truth, as ``dest``."""
    from huxley_casadi.io import Animal, load_animals, read_provenance, write_animals

    full = load_animals(src, smooth_length=False)
    prov = read_provenance(src)
    sub = [Animal(id=a.id, mass=a.mass, fibre_length_rest=a.fibre_length_rest,
                  temperature=a.temperature, notes="fault-injection subset",
                  trials=[a.trial(n) for n in names if n in a.trial_names])
           for a in (full[k] for k in animals)]
    keep = {k: v for k, v in prov.items() if k != "truth"}
    if "truth" in prov:
        keep["truth"] = {str(k): prov["truth"][str(k)] for k in animals}
    write_animals(dest, sub, provenance=keep, force=True)
    return dest


def study_command(data: Path, out: Path, options: list[str]) -> list[str]:
    return [sys.executable, "-m", "huxley_casadi.cli", "study", "--data", str(data),
            "--out", str(out), *options]


def numbers(out: Path) -> dict:
    """The results a rerun must reproduce, by file."""
    got = {}
    for p in sorted((out / "identification").glob("animal_*.json")):
        if p.name.endswith(".checkpoint.json"):
            continue
        d = json.loads(p.read_text())
        got[p.name] = {k: d.get(k) for k in ("static", "dynamic", "rmse_rel", "fim")}
    for p in sorted((out / "energetics").glob("energetics_*.json")):
        d = json.loads(p.read_text())
        got[p.name] = {k: d.get(k) for k in ("c1", "c2", "c3", "c1_se", "c2_se", "c3_se")}
    cv = out / "crossval" / "crossval.json"
    if cv.exists():
        got["crossval"] = json.loads(cv.read_text())["matrix"]
    return got


def _children_of(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (from /proc; empty where there is none)."""
    kids = set()
    for d in Path("/proc").glob("[0-9]*"):
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(d.name))
    return kids


def _alive(pids) -> list[int]:
    out = []
    for p in pids:
        try:
            os.kill(p, 0)
            stat = Path(f"/proc/{p}/stat").read_text() if Path("/proc").exists() else ""
            if " Z " not in stat:          # (a zombie has exited)
                out.append(p)
        except (OSError, ProcessLookupError):
            pass
    return out


def kill_and_rerun(data: Path, out: Path, options: list[str], delay: float,
                   timeout: float) -> tuple[bool, str]:
    """Start a study into ``out``, SIGKILL it after ``delay`` s, rerun it to completion.
    Returns (whether the workers died with it, what the rerun printed on failure)."""
    p = subprocess.Popen(study_command(data, out, options), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    kids: set[int] = set()
    t_end = time.monotonic() + delay
    while time.monotonic() < t_end and p.poll() is None:
        kids |= _children_of(p.pid)
        time.sleep(0.05)
    kids |= _children_of(p.pid)
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
    p.wait()
    time.sleep(10)
    survivors = _alive(kids)
    for s in survivors:                 # (not to disturb the rerun)
        os.kill(s, signal.SIGKILL)
    r = subprocess.run(study_command(data, out, options), capture_output=True, text=True,
                       timeout=timeout)
    return not survivors, "" if r.returncode == 0 else f"rerun exit {r.returncode}: {r.stderr[-400:]}"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    study_opts = argv[argv.index("--") + 1:] if "--" in argv else None
    own = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None,
                    help="recording (default: a subset of data/virtual_lab.h5)")
    ap.add_argument("--kills", type=int, default=3, help="kills (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill times (default: %(default)s)")
    ap.add_argument("--out", type=Path, default=Path("results/fault_injection"),
                    help="working directory (default: %(default)s)")
    ap.add_argument("--timeout", type=float, default=900.0,
                    help="bound on each study run [s] (default: %(default)s)")
    args = ap.parse_args(own)
    options = study_opts if study_opts is not None else DEFAULT_STUDY
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.data or write_subset(ROOT / "data" / "virtual_lab.h5", args.out / "data.h5")
    clean = args.out / "clean"
    t0 = time.perf_counter()
    r = subprocess.run(study_command(data, clean, [*options, "--fresh"]), capture_output=True,
                       text=True, timeout=args.timeout)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        print(f"clean run failed (exit {r.returncode}): {r.stderr[-400:]}", file=sys.stderr)
        return 1
    ref = numbers(clean)
    print(f"clean run: {wall:.1f} s, {len(ref)} result files")
    rng = random.Random(args.seed)
    ok = True
    for i in range(args.kills):
        out = args.out / f"kill_{i + 1}"
        if out.exists():
            shutil.rmtree(out)
        delay = rng.uniform(0.05, 0.95) * wall
        workers_died, failure = kill_and_rerun(data, out, options, delay, args.timeout)
        got = numbers(out) if not failure else {}
        same = not failure and got == ref
        ok &= same and workers_died
        print(f"kill {i + 1} at {delay:.1f} s: rerun {'matches the clean run' if same else 'DIFFERS'}"
              f"{'' if workers_died else '; workers outlived the kill'}"
              f"{'; ' + failure if failure else ''}", flush=True)
        if not same and not failure:
            for k in sorted(set(ref) | set(got)):
                if ref.get(k) != got.get(k):
                    print(f"  {k} differs", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
