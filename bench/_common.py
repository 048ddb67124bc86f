"""Shared bits of the benchmarks: what machine the figures were measured on."""

from __future__ import annotations

import os
import platform


def machine() -> dict:
    """CPU model, core count and Python version of this machine."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version()}
