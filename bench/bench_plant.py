"""Plant speed: RK4 steps/s of the full model for one vehicle, vehicle-steps/s batched.

Run: ``python bench/bench_plant.py`` (add ``--small`` for a quick check, ``--repeats R``).
Each batch size N is measured ``R`` times, every time right after the single-vehicle reference
(the compiled RK4 loop of one vehicle, ``rk4_inplace``) in the same run, so that the ratio
batched / single reads through the machine's load; the spread (min, median, max) is printed
beside ``os.getloadavg()``. Wall-clock rates say what this machine did now; per CPU-second
rates (all threads) say what each busy core did, less sensitive to other processes.

Targets (issue 13): at N = 10,000 on 2 cores at least 3,000,000 vehicle-steps/s, and 10,000
vehicles in at most 1 GB RSS. (Issue 2: 50,000 steps/s single.)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

from plant.params import load_params  # noqa: E402
from plant.sim import BatchSimulator, Simulator  # noqa: E402
from plant.trim import trim  # noqa: E402
from plant.vehicle import new_work, rk4_inplace  # noqa: E402
from plant.wind import BatchWind, Composite, StepGust  # noqa: E402

SIZES = (1, 100, 1000, 10_000)
TARGET_N = 10_000
TARGET_RATE = 3_000_000  # vehicle-steps/s at N = 10,000
TARGET_RSS_MB = 1024


def _timed(fn) -> tuple[float, float]:
    """(wall s, CPU s of the whole process) of one call."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def _rss_mb() -> float:
    """Resident set size of this process now (MB)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _spread(values: list[float]) -> dict:
    return {"min": min(values), "median": statistics.median(values), "max": max(values),
            "runs": values}


def run(small: bool = False, repeats: int | None = None) -> dict:
    """Measure and return the figures (``small`` for a seconds-long smoke run)."""
    import numba

    load_start = os.getloadavg()
    p = load_params()
    tr = trim(p)
    repeats = repeats or (1 if small else 5)
    single_steps = 2_000 if small else 100_000
    batch_steps = 200 if small else 1_000_000  # vehicle-steps per batched call
    x = tr.x.copy()
    work = new_work()
    still = np.zeros(3)
    rk4_inplace(x, tr.u, still, p.vector, 1e-3, 1, work)  # compile

    def single() -> float:
        return single_steps / _timed(
            lambda: rk4_inplace(x, tr.u, still, p.vector, 1e-3, single_steps, work))[0]

    sim = Simulator(p, tr.x)
    sim.step(tr.u, 10)
    n_py = single_steps // 10
    py = [n_py / _timed(lambda: sim.step(tr.u, n_py))[0] for _ in range(repeats)]

    out = {"machine": machine(), "threads": numba.get_num_threads(), "repeats": repeats,
           "simulator_steps_per_s": statistics.median(py), "simulator": _spread(py),
           "batched": {}}
    refs: list[float] = []
    rss_before = rss_after = None
    for n in SIZES if not small else SIZES[:3]:
        if n == TARGET_N:
            rss_before = _rss_mb()
        bs = BatchSimulator(p, np.repeat(tr.x[None, :], n, axis=0))
        bs.step(tr.u, n=1)  # compile
        k = max(4, batch_steps // n)
        wall, cpu, ref = [], [], []
        for _ in range(repeats):
            ref.append(single())
            w, c = _timed(lambda bs=bs, k=k: bs.step(tr.u, n=k))
            wall.append(n * k / w)
            cpu.append(n * k / max(c, 1e-9))
        refs += ref
        out["batched"][str(n)] = {
            "steps_per_call": k, "vehicle_steps_per_s": _spread(wall),
            "vehicle_steps_per_cpu_s": _spread(cpu), "single_reference": _spread(ref),
            "ratio_to_single": statistics.median(wall) / statistics.median(ref)}
        if n == TARGET_N:
            rss_after = _rss_mb()
    out["single_steps_per_s"] = statistics.median(refs)
    out["single_reference"] = _spread(refs)
    if not small:  # the campaign's pattern: 4 steps per call, a new wind at every step
        n = TARGET_N
        u = np.repeat(tr.u[None, :], n, axis=0)
        bs = BatchSimulator(p, np.repeat(tr.x[None, :], n, axis=0))
        bw = BatchWind([Composite(StepGust(0.5, [3.0, 0.0, 0.0])) for _ in range(n)], bs.dt)
        bs.step_winds(u, bw.block(4))  # compile
        calls = max(1, 100_000 // n)
        wall = []
        for _ in range(repeats):
            wall.append(calls * 4 * n / _timed(
                lambda: [bs.step_winds(u, bw.block(4)) for _ in range(calls)])[0])
        out["step_winds_10000"] = _spread(wall)
    out["rss_mb_at_10000"] = rss_after
    out["rss_mb_before_10000"] = rss_before
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["loadavg"] = {"start": load_start, "end": os.getloadavg()}
    return out


def _fmt(s: dict) -> str:
    return f"{s['median']:>12,.0f}  ({s['min']:,.0f} .. {s['max']:,.0f})"


def report(r: dict) -> None:
    """Print the figures."""
    m = r["machine"]
    print(f"plant benchmark on {m['cpu']} ({m['cores']} cores, {r['threads']} numba threads), "
          f"Python {m['python']}; median (min .. max) of {r['repeats']} runs")
    la, lb = r["loadavg"]["start"], r["loadavg"]["end"]
    print(f"  load average (1, 5, 15 min)         : start {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}, "
          f"end {lb[0]:.2f} {lb[1]:.2f} {lb[2]:.2f}")
    print(f"  single vehicle, compiled RK4 loop   : {_fmt(r['single_reference'])} steps/s "
          "(the reference; target >= 50,000)")
    print(f"  single vehicle, Simulator.step()    : {_fmt(r['simulator'])} steps/s "
          "(10,000 steps a call, no wind)")
    for n, b in r["batched"].items():
        tgt = f"  (target >= {TARGET_RATE:,})" if n == str(TARGET_N) else ""
        print(f"  batched N = {n:>6}, wall            : {_fmt(b['vehicle_steps_per_s'])} "
              f"vehicle-steps/s, x{b['ratio_to_single']:.2f} the single reference beside it"
              f"{tgt}")
        print(f"  batched N = {n:>6}, per CPU-second  : {_fmt(b['vehicle_steps_per_cpu_s'])} "
              "vehicle-steps per CPU-s (all threads)")
    if "step_winds_10000" in r:
        print(f"  N = 10000, 4 steps a call, winds    : {_fmt(r['step_winds_10000'])} "
              "vehicle-steps/s (BatchWind + step_winds, the campaign's pattern)")
    if r["rss_mb_at_10000"] is not None:
        print(f"  RSS with N = 10000                  : {r['rss_mb_at_10000']:.0f} MB "
              f"({r['rss_mb_before_10000']:.0f} MB before it; target <= {TARGET_RSS_MB} MB)")
    print(f"  peak RSS of the process             : {r['peak_rss_mb']:.0f} MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeats", type=int, help="runs per figure (default 5, 1 with --small)")
    a = ap.parse_args()
    r = run(a.small, a.repeats)
    if a.json:
        print(json.dumps(r, indent=2))
    else:
        report(r)


if __name__ == "__main__":
    main()
