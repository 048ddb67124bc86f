"""Shared bits of the benchmarks: what machine the figures were measured on, the gains file
the HIL benchmarks fly, and the ``--small`` / ``--json`` command line."""

from __future__ import annotations

import argparse
import json
import os
import platform
from collections.abc import Callable
from pathlib import Path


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


def gains_file(tmp: Path) -> Path:
    """The gains file hil-fc will fly: $SAUCER_GAINS or ./saucer_gains.json, else designed once
    into ``tmp`` by the same path hil-fc's default law takes (controller.loader.make_law)."""
    from controller.loader import make_law

    g = Path(os.environ.get("SAUCER_GAINS", "saucer_gains.json"))
    if not g.exists():
        g = tmp / "gains.json"
        make_law(str(g))  # designs and writes it
    return g.resolve()


def cli(doc: str, run: Callable[[bool], dict], report: Callable[[dict], None]) -> None:
    """A benchmark's command line: ``--small`` (a quick check), ``--json`` (the figures as
    JSON instead of ``report``'s lines)."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = run(a.small)
    if a.json:
        print(json.dumps(r, indent=2))
    else:
        report(r)
