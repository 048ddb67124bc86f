"""Campaign speed: flights per second and simulated seconds per wall second of ``hil-sim
campaign``, in process and on a local Dask cluster (2 workers x 1 thread, 127.0.0.1).

Run: ``python bench/bench_campaign.py`` (add ``--small`` for a quick check, ``--flights N`` and
``--duration S`` to size it). Target (issue 6): 1,000 flights of 60 s at 1 kHz in about a minute
on 2 cores, i.e. 60 M vehicle-steps/min (1 M vehicle-steps/s). The plant alone (bench_plant.py,
same machine, same run) is the baseline the campaign figure should be read against; the machine's
load average is printed because a shared machine changes every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from controller.design import design_attitude, gains_document  # noqa: E402
from plant.params import load_params  # noqa: E402
from plant.sim import BatchSimulator  # noqa: E402
from plant.trim import trim  # noqa: E402
from sim.campaign import load_campaign, run_campaign, run_chunk, sample_flights  # noqa: E402


def _plant_baseline(p, n: int, steps: int) -> tuple[float, float]:
    """Vehicle-steps per wall second and per CPU second of the bare batched plant (N = n,
    wind held, one call) on this machine now."""
    tr = trim(p, altitude=3.0)
    bs = BatchSimulator(p, np.repeat(tr.x[None, :], n, axis=0))
    bs.step(tr.u, n=1)
    t0, c0 = time.perf_counter(), time.process_time()
    bs.step(tr.u, n=steps)
    return (n * steps / (time.perf_counter() - t0),
            n * steps / max(time.process_time() - c0, 1e-9))


def _figures(res, c) -> dict:
    n = len(res.rows)
    return {"executor": res.executor, "flights": n, "wall_s": res.wall_s,
            "cluster_start_s": res.setup_s,
            "flights_per_s": n / res.wall_s, "sim_s_per_wall_s": n * c.duration / res.wall_s,
            "vehicle_steps_per_s": res.vehicle_steps / res.wall_s, "cpu_s": res.cpu_s,
            "vehicle_steps_per_cpu_s": res.vehicle_steps / max(res.cpu_s, 1e-9)}


def run(small: bool = False, flights: int | None = None, duration: float | None = None,
        doc: dict | None = None) -> dict:
    """Measure and return the figures (``small`` for a seconds-long smoke run; ``doc`` a gains
    document, designed now when not given)."""
    p = load_params()
    doc = doc or gains_document(design_attitude(p), p)
    flights = flights or (4 if small else 1000)
    duration = duration or (2.0 if small else 60.0)
    c = load_campaign("default")
    box = dict(c.box)
    box["gust_time_s"] = (min(box["gust_time_s"][0], duration / 2),
                          min(box["gust_time_s"][1], duration / 2))
    c = c.with_(flights=flights, duration=duration, designs=("h2hinf",),
                chunk=min(c.chunk, max(1, (flights + 1) // 2)), box=box)
    # compile and load every kernel once, outside the timing
    run_chunk(c.with_(duration=1.0), p, {"h2hinf": doc}, sample_flights(c)[:2])
    out = {"machine": machine(), "load_average_1min": os.getloadavg()[0],
           "campaign": {"flights": flights, "duration_s": duration, "designs": list(c.designs),
                        "chunk": c.chunk}}
    (out["plant_baseline_vehicle_steps_per_s"],
     out["plant_baseline_vehicle_steps_per_cpu_s"]) = _plant_baseline(
        p, c.chunk, 200 if small else 20_000)
    docs = {"h2hinf": doc}
    out["in_process"] = _figures(run_campaign(c, p, docs, progress=False), c)
    out["dask_local"] = _figures(run_campaign(c, p, docs, dask="local", progress=False), c)
    out["load_average_1min_after"] = os.getloadavg()[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--flights", type=int)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = run(a.small, a.flights, a.duration)
    if a.json:
        print(json.dumps(r, indent=2))
        return
    m = r["machine"]
    cc = r["campaign"]
    print(f"campaign benchmark on {m['cpu']} ({m['cores']} cores), Python {m['python']}, "
          f"load average {r['load_average_1min']:.2f} before / "
          f"{r['load_average_1min_after']:.2f} after")
    print(f"  {cc['flights']} flights of {cc['duration_s']:g} s, design {cc['designs']}, "
          f"{cc['chunk']} flights per batch")
    print(f"  bare batched plant (N = {cc['chunk']})   : "
          f"{r['plant_baseline_vehicle_steps_per_s']:>12,.0f} vehicle-steps/s "
          f"({r['plant_baseline_vehicle_steps_per_cpu_s']:,.0f} per CPU-s)")
    for key in ("in_process", "dask_local"):
        f = r[key]
        print(f"  {f['executor']:<40}: {f['flights_per_s']:8.2f} flights/s, "
              f"{f['sim_s_per_wall_s']:8.0f} sim s/wall s, "
              f"{f['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s "
              f"({f['vehicle_steps_per_cpu_s']:,.0f} per CPU-s), {f['wall_s']:.1f} s wall"
              + (f" (+{f['cluster_start_s']:.1f} s cluster start)"
                 if f["cluster_start_s"] else ""))
    print("  target: 1,000 flights of 60 s in about a minute = 16.7 flights/s, "
          "1,000 sim s/wall s, 1,000,000 vehicle-steps/s")


if __name__ == "__main__":
    main()
