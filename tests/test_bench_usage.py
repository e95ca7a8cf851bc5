"""`setreps bench` measures a whole run in a process of its own: its peak resident memory is
the command's, not the benchmark's (Linux keeps the high-water mark across fork and exec)."""

from __future__ import annotations

import os
import sys

import numpy as np

from setreps.bench import child_usage


def test_a_child_reports_its_own_peak_not_the_parents():
    ballast = np.ones(40_000_000)  # 320 MB resident in this process
    allocate = "import numpy as np; a = np.ones(12_500_000); print(a.sum())"  # 100 MB in the child
    usage, out = child_usage([sys.executable, "-c", allocate], dict(os.environ))
    assert ballast.sum() > 0
    assert usage["code"] == 0 and "12500000" in out
    assert 100 <= usage["maxrss_kb"] / 1024 < 250
    assert usage["wall"] > 0 and usage["cpu"] > 0


def test_the_exit_code_is_the_commands():
    usage, _ = child_usage([sys.executable, "-c", "raise SystemExit(3)"], dict(os.environ))
    assert usage["code"] == 3
