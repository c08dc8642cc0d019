"""The fault-injection check in its reduced form: one study killed (SIGKILL) at a seeded
random moment, rerun, and compared with a clean run number for number
(scripts/fault_injection.py; its full form kills more often)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not Path("/proc").exists(),
                                reason="finds the killed study's workers through /proc")


def test_a_killed_study_reruns_to_the_numbers_of_a_clean_run(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "fault_injection.py"),
                        "--kills", "1", "--seed", "1", "--out", str(tmp_path),
                        "--timeout", "600"],
                       capture_output=True, text=True, cwd=ROOT, timeout=1500)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "kill 1 at" in p.stdout and "rerun matches the clean run" in p.stdout
    assert "outlived" not in p.stdout
