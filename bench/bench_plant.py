"""Plant speed: RK4 steps/s of the full model for one vehicle, vehicle-steps/s batched.

Run: ``python bench/bench_plant.py`` (add ``--small`` for a quick check). Targets (issue 2):
at least 50,000 steps/s single and 2,000,000 vehicle-steps/s at N = 1000 on 2 cores.
"""

from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cli, machine  # noqa: E402

from plant.params import load_params  # noqa: E402
from plant.sim import BatchSimulator, Simulator  # noqa: E402
from plant.trim import trim  # noqa: E402
from plant.vehicle import new_work, rk4_inplace  # noqa: E402


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(small: bool = False) -> dict:
    """Measure and return the figures (``small`` for a seconds-long smoke run)."""
    p = load_params()
    tr = trim(p)
    steps = 2_000 if small else 200_000
    repeats = 1 if small else 3
    x = tr.x.copy()
    work = new_work()
    wind = np.zeros(3)
    rk4_inplace(x, tr.u, wind, p.vector, 1e-3, 1, work)  # compile
    t_core = _best(lambda: rk4_inplace(x, tr.u, wind, p.vector, 1e-3, steps, work), repeats)

    sim = Simulator(p, tr.x)
    sim.step(tr.u, 10)
    n_py = steps // 10
    t_py = _best(lambda: sim.step(tr.u, n_py), repeats)

    out = {"machine": machine(), "single_steps_per_s": steps / t_core,
           "simulator_step_calls_per_s": n_py / t_py, "batched": {}}
    sizes = (1, 100, 1000) if small else (1, 100, 1000, 10_000)
    for n in sizes:
        bs = BatchSimulator(p, np.repeat(tr.x[None, :], n, axis=0))
        bs.step(tr.u, n=1)
        k = max(4, (200 if small else 2_000_000) // n)
        t_b = _best(lambda bs=bs, k=k: bs.step(tr.u, n=k), repeats)
        out["batched"][str(n)] = n * k / t_b
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def report(r: dict) -> None:
    """Print the figures."""
    m = r["machine"]
    print(f"plant benchmark on {m['cpu']} ({m['cores']} cores), Python {m['python']}")
    print(f"  single vehicle, compiled RK4 loop : {r['single_steps_per_s']:>14,.0f} steps/s "
          "(target >= 50,000)")
    print(f"  single vehicle, Simulator.step()  : {r['simulator_step_calls_per_s']:>14,.0f} "
          "steps/s (Python loop, wind sampled per step)")
    for n, v in r["batched"].items():
        tgt = "  (target >= 2,000,000)" if n == "1000" else ""
        print(f"  batched N = {n:>6}                : {v:>14,.0f} vehicle-steps/s{tgt}")
    print(f"  peak RSS                          : {r['peak_rss_mb']:.0f} MB")


def main() -> None:
    cli(__doc__, run, report)


if __name__ == "__main__":
    main()
