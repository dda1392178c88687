"""Where a result came from, recorded in every result file (the experiments' and ``qsne eval``'s):
the commit of the source tree the package runs from (and whether it had uncommitted changes;
None for an installed wheel, which has no git), the UTC date, the machine and its load."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path

# the checkout the package runs from (for an editable install or a source tree)
ROOT = Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else what platform knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args: str) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def provenance() -> dict:
    """commit (None outside a git checkout), dirty (uncommitted changes to tracked files),
    date_utc, machine (cpu, cores, 1-minute load)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return dict(commit=_git("rev-parse", "HEAD"), dirty=None if status is None else bool(status),
                date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                machine=dict(cpu=cpu_model(), cores=os.cpu_count(), load_avg_1min=os.getloadavg()[0]))
