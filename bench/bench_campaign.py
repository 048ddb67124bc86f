"""Campaign and offline-flight speed: flights per second and simulated seconds per wall second of
``hil-sim campaign`` (the closed loop of sim/loop.py, on the flight computers' estimators by
default), in process and on a local Dask cluster (2 workers x 1 thread, 127.0.0.1), beside the
bare batched plant's vehicle-steps/s in the same run (the same N, thread count and call pattern:
4 physics steps a call with a wind per step); and one offline flight (``hil-sim --scenario
paper --controllers h2hinf --no-envelope``: the flight itself) and the envelope search (the
largest gust ridden out, one batch), beside the bare single-vehicle plant.

Run: ``python bench/bench_campaign.py`` (``--small`` for a quick check, ``--flights N`` and
``--duration S`` to size it, ``--estimate truth`` to fly on truth). Targets (issue 13): 1,000
flights of 60 s (1 kHz physics, 250 Hz flight computer with the estimator) in at most 60 s in
process (>= 16.7 flights/s), the campaign's vehicle-steps/s within 1.5x of the bare plant's; one
offline flight >= 500x real time; the envelope search <= 2 s. The machine's load average is
printed because a shared machine changes every figure.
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

from controller.design import design_attitude, gains_document, load_gains  # noqa: E402
from plant.params import load_params  # noqa: E402
from plant.sim import BatchSimulator  # noqa: E402
from plant.trim import trim  # noqa: E402
from sim.campaign import load_campaign, run_campaign, run_chunk, sample_flights  # noqa: E402


def _plant_baseline(p, n: int, steps: int, threads: int = 1) -> tuple[float, float]:
    """Vehicle-steps per wall second and per CPU second of the bare batched plant on this
    machine now: N = n vehicles, ``threads`` numba threads, the closed loop's pattern (4 physics
    steps a call, a wind per step, :meth:`plant.sim.BatchSimulator.step_winds`)."""
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    tr = trim(p, altitude=3.0)
    bs = BatchSimulator(p, np.repeat(tr.x[None, :], n, axis=0))
    u = np.ascontiguousarray(np.repeat(np.asarray(tr.u, float)[None, :], n, axis=0))
    winds = np.zeros((4, n, 3))
    bs.step_winds(u, winds)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps // 4):
        bs.step_winds(u, winds)
    return (n * (steps // 4) * 4 / (time.perf_counter() - t0),
            n * (steps // 4) * 4 / max(time.process_time() - c0, 1e-9))


def _offline(p, doc: dict, small: bool, estimate: str) -> dict:
    """One offline flight of the paper scenario (h2hinf; the flight itself, after a warm-up
    flight) and the envelope search, beside the bare single-vehicle plant (plant.sim.Simulator,
    4 steps a call, the scenario's wind) over the same simulated time."""
    from controller.design import make_law
    from plant.scenario import load_scenario
    from plant.sim import Simulator
    from sim.offline import fly, initial_state, largest_gust

    sc = load_scenario("paper")
    if small:
        sc = sc.with_(duration=4.0, wind=[{"type": "step", "t": 2.0, "north": 3.0}])
    law = make_law(doc, "h2hinf", p["environment.gravity"])
    fly(sc.with_(duration=1.0), p, law, estimate=estimate)  # compiled and loaded
    t0 = time.perf_counter()
    rec = fly(sc, p, law, estimate=estimate)
    flight_s = time.perf_counter() - t0
    sim = Simulator(sc.plant_params(p), initial_state(sc, p), wind=sc.make_wind())
    u = np.asarray(doc["trim"]["u"], float)
    steps = int(round(sc.duration * 250))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(u, 4)
    plant_s = time.perf_counter() - t0
    out = {"scenario": sc.name, "estimate": rec.summary["estimate"],
           "sim_s": sc.duration, "flight_wall_s": flight_s,
           "x_real_time": sc.duration / flight_s, "bare_plant_wall_s": plant_s,
           "bare_plant_x_real_time": sc.duration / plant_s}
    if not small:
        largest_gust(sc, p, law, estimate=estimate)  # compiled and loaded (parallel kernel)
        t0 = time.perf_counter()
        out["largest_gust_mps"] = largest_gust(sc, p, law, estimate=estimate)
        out["envelope_wall_s"] = time.perf_counter() - t0
    return out


def _figures(res, c) -> dict:
    n = len(res.rows)
    return {"executor": res.executor, "flights": n, "wall_s": res.wall_s,
            "cluster_start_s": res.setup_s,
            "flights_per_s": n / res.wall_s, "sim_s_per_wall_s": n * c.duration / res.wall_s,
            "vehicle_steps_per_s": res.vehicle_steps / res.wall_s, "cpu_s": res.cpu_s,
            "vehicle_steps_per_cpu_s": res.vehicle_steps / max(res.cpu_s, 1e-9)}


def run(small: bool = False, flights: int | None = None, duration: float | None = None,
        doc: dict | None = None, estimate: str = "estimator", threads: int | None = None) -> dict:
    """Measure and return the figures (``small`` for a seconds-long smoke run; ``doc`` a gains
    document, else the file $SAUCER_GAINS names (run_all.py designs one for every benchmark),
    else designed now; ``threads`` the numba threads of the campaign in process and of the bare
    plant beside it, every core by default)."""
    import numba

    threads = threads or int(numba.config.NUMBA_NUM_THREADS)
    p = load_params()
    gains = os.environ.get("SAUCER_GAINS")
    if doc is None and gains and Path(gains).is_file():
        doc = load_gains(gains)
    doc = doc or gains_document(design_attitude(p), p)
    flights = flights or (4 if small else 1000)
    duration = duration or (2.0 if small else 60.0)
    c = load_campaign("default")
    box = dict(c.box)
    box["gust_time_s"] = (min(box["gust_time_s"][0], duration / 2),
                          min(box["gust_time_s"][1], duration / 2))
    c = c.with_(flights=flights, duration=duration, designs=("h2hinf",),
                chunk=min(c.chunk, max(1, (flights + 1) // 2)), box=box, estimate=estimate)
    # compile and load every kernel once, outside the timing
    run_chunk(c.with_(duration=1.0), p, {"h2hinf": doc}, sample_flights(c)[:2])
    out = {"machine": machine(), "load_average_1min": os.getloadavg()[0],
           "campaign": {"flights": flights, "duration_s": duration, "designs": list(c.designs),
                        "chunk": c.chunk, "estimate": c.estimate, "threads": threads}}
    docs = {"h2hinf": doc}
    nv = c.chunk * len(c.designs)
    (out["plant_baseline_vehicle_steps_per_s"],
     out["plant_baseline_vehicle_steps_per_cpu_s"]) = _plant_baseline(
        p, nv, 200 if small else 20_000, threads)
    out["in_process"] = _figures(run_campaign(c, p, docs, progress=False, threads=threads), c)
    out["in_process"]["plant_over_campaign"] = (out["plant_baseline_vehicle_steps_per_s"]
                                                / out["in_process"]["vehicle_steps_per_s"])
    out["dask_local"] = _figures(run_campaign(c, p, docs, dask="local", progress=False), c)
    out["dask_local"]["speed_up"] = (out["dask_local"]["flights_per_s"]
                                     / out["in_process"]["flights_per_s"])
    out["offline"] = _offline(p, doc, small, estimate)
    out["load_average_1min_after"] = os.getloadavg()[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--flights", type=int)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--estimate", default="estimator",
                    choices=("estimator", "truth", "truth-noise"))
    ap.add_argument("--threads", type=int, help="numba threads in process (default: every core)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = run(a.small, a.flights, a.duration, estimate=a.estimate, threads=a.threads)
    if a.json:
        print(json.dumps(r, indent=2))
        return
    m = r["machine"]
    cc = r["campaign"]
    print(f"campaign benchmark on {m['cpu']} ({m['cores']} cores), Python {m['python']}, "
          f"load average {r['load_average_1min']:.2f} before / "
          f"{r['load_average_1min_after']:.2f} after")
    print(f"  {cc['flights']} flights of {cc['duration_s']:g} s on the {cc['estimate']}, design "
          f"{cc['designs']}, {cc['chunk']} flights per batch")
    print(f"  bare batched plant (N = {cc['chunk']}, {cc['threads']} threads)  : "
          f"{r['plant_baseline_vehicle_steps_per_s']:>12,.0f} vehicle-steps/s "
          f"({r['plant_baseline_vehicle_steps_per_cpu_s']:,.0f} per CPU-s)")
    for key in ("in_process", "dask_local"):
        f = r[key]
        print(f"  {f['executor']:<40}: {f['flights_per_s']:8.2f} flights/s, "
              f"{f['sim_s_per_wall_s']:8.0f} sim s/wall s, "
              f"{f['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s "
              f"({f['vehicle_steps_per_cpu_s']:,.0f} per CPU-s), {f['wall_s']:.1f} s wall"
              + (f" (+{f['cluster_start_s']:.1f} s cluster start)"
                 if f["cluster_start_s"] else "")
              + (f"; plant / campaign {f['plant_over_campaign']:.2f}x"
                 if "plant_over_campaign" in f else "")
              + (f"; speed-up {f['speed_up']:.2f}x" if "speed_up" in f else ""))
    o = r["offline"]
    print(f"  offline flight ({o['scenario']}, h2hinf, {o['estimate']}): {o['sim_s']:g} s flown in "
          f"{o['flight_wall_s']:.3f} s = {o['x_real_time']:.0f}x real time (bare plant alone "
          f"{o['bare_plant_x_real_time']:.0f}x)"
          + (f"; envelope search {o['envelope_wall_s']:.2f} s (largest gust "
             f"{o['largest_gust_mps']:.3f} m/s)" if "envelope_wall_s" in o else ""))
    print("  targets: >= 16.7 flights/s in process (1,000 flights of 60 s in 60 s), plant / "
          "campaign <= 1.5x; offline flight >= 500x real time; envelope search <= 2 s")


if __name__ == "__main__":
    main()
