"""What the benchmark reports say about the machine they ran on (imported by the benchmark
scripts beside it: ``python benchmarks/<bench>.py`` puts this folder first on ``sys.path``)."""
from __future__ import annotations

from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ("" where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""
