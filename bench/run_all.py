"""``make bench``: every benchmark, its figures in ``bench/results.json`` and a readable table.

Each figure is printed with the machine it was measured on. ``--small`` runs every benchmark on
a tiny size (what the test suite does, to check that each one runs); timings from the suite are
never asserted.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

BENCHES = ("bench_plant", "bench_estimator", "bench_synthesis", "bench_campaign", "bench_cycle",
           "bench_hil", "bench_parser")


def _flatten(prefix: str, obj, rows: list) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, rows)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        rows.append((prefix, obj))


def _run_benches(names: list[str], small: bool, results: dict, failed: list[str]) -> None:
    """Run each benchmark, its figures (or its error) into ``results``."""
    for name in names:
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(name)
            results[name] = mod.run(small=small)
            results[name]["bench_wall_s"] = time.perf_counter() - t0
        except Exception:  # noqa: BLE001 - report every benchmark, then fail
            traceback.print_exc()
            failed.append(name)
            results[name] = {"error": traceback.format_exc(limit=3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="tiny sizes (a smoke run)")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    ap.add_argument("--only", help="comma-separated subset of " + ",".join(BENCHES))
    a = ap.parse_args(argv)
    names = a.only.split(",") if a.only else list(BENCHES)
    results: dict = {"created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                     "small": a.small}
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        # the HIL benchmarks fly one gains file: designed once here unless the user has one
        from _common import gains_file

        os.environ["SAUCER_GAINS"] = str(gains_file(Path(tmp)))
        _run_benches(names, a.small, results, failed)
    Path(a.out).write_text(json.dumps(results, indent=2, default=str))
    rows: list = []
    for name in names:
        _flatten(name, {k: v for k, v in results[name].items() if k != "machine"}, rows)
    width = max((len(k) for k, _ in rows), default=10)
    print()
    m = next((results[n].get("machine") for n in names if "machine" in results[n]), None)
    if m:
        print(f"measured on {m.get('cpu')} ({m.get('cores')} cores)")
    for k, v in rows:
        print(f"  {k:<{width}}  {v:>16,.3f}" if isinstance(v, float) else
              f"  {k:<{width}}  {v:>16,}")
    print(f"\nwrote {a.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
