"""Estimator speed: microseconds per `Estimator.update_imu`, per `healthy`, per `update_gps`.

Run: ``python bench/bench_estimator.py`` (add ``--small`` for a quick check). The estimator runs
at 250 Hz inside hil-fc's lockstep loop (IMU) and 10 Hz (GNSS); it is fed here, after it has
converged at rest, level, the readings of the project's default sensors (plant.sensors), as
hil-fc would be. ``first_use_ms`` is the first `Estimator` of the process and its first
`update_imu`: building it compiles the kernels or loads them from numba's cache (hil-fc pays
that at start-up, in `make_estimator`); it is near zero when an earlier benchmark of the same
process (bench/run_all.py) already did.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cli, machine  # noqa: E402

from controller.estimator import Estimator  # noqa: E402
from plant.geodesy import Home  # noqa: E402
from plant.params import load_params  # noqa: E402
from plant.sensors import SensorConfig, SensorSuite  # noqa: E402

IMU_DT = 0.004  # s, 250 Hz
G = 9.80665


def _readings(n: int, seed: int = 14) -> tuple[list, list]:
    """`n` IMU samples at rest, level, and the GNSS fixes due among them (sample index, fix)."""
    home = Home(*load_params().home)
    sensors = SensorSuite(SensorConfig(), home, seed=seed)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    force = np.array([0.0, 0.0, -G])
    zero = np.zeros(3)
    imus, fixes = [], []
    for k in range(n):
        t = k * IMU_DT
        imus.append(sensors.imu(t, q, zero, force, zero, zero))
        fix = sensors.gps(t, zero, zero)
        if fix is not None:
            fixes.append((k, fix))
    return imus, fixes


def _best_per_call(fn, items: list, repeats: int) -> float:
    """Best over `repeats` of the mean time of ``fn(item)`` over `items` (s)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        best = min(best, (time.perf_counter() - t0) / len(items))
    return best


def run(small: bool = False) -> dict:
    """Measure and return the figures (``small`` for a seconds-long smoke run)."""
    warm = 1500  # 6 s: aligned, converged, a fix fused: the healthy, steady-state path
    n = 1000 if small else 10_000
    repeats = 1 if small else 5
    imus, fixes = _readings(warm + n * repeats)
    home = Home(*load_params().home)
    gps_at = dict(fixes)

    t0 = time.perf_counter()
    est = Estimator(home)
    est.update_imu(imus[0])
    first_use = time.perf_counter() - t0
    for k in range(1, warm):
        est.update_imu(imus[k])
        if k in gps_at:
            est.update_gps(gps_at[k])
    assert est.healthy, est.health()

    # update_imu on fresh samples (time must increase), one block of n per repeat, with the
    # block's fixes fused where they fall (each timed, and its time taken out of the block's)
    best_imu = float("inf")
    gps_times = []
    perf = time.perf_counter
    for r in range(repeats):
        t_gps = 0.0
        t0 = perf()
        for k in range(warm + r * n, warm + (r + 1) * n):
            est.update_imu(imus[k])
            fix = gps_at.get(k)
            if fix is not None:
                t1 = perf()
                est.update_gps(fix)
                dt = perf() - t1
                t_gps += dt
                gps_times.append(dt)
        best_imu = min(best_imu, (perf() - t0 - t_gps) / n)
    n_fix = len(gps_times)
    gps_median = sorted(gps_times)[n_fix // 2] if n_fix else float("nan")

    best_healthy = _best_per_call(lambda _: est.healthy, list(range(n)), repeats)
    best_health = _best_per_call(lambda _: est.health(), list(range(n // 10)), repeats)
    return {"machine": machine(), "update_imu_us": best_imu * 1e6,
            "healthy_us": best_healthy * 1e6, "update_gps_us": gps_median * 1e6,
            "health_us": best_health * 1e6, "first_use_ms": first_use * 1e3,
            "samples": n, "fixes": n_fix}


def report(r: dict) -> None:
    """Print the figures."""
    m = r["machine"]
    print(f"estimator benchmark on {m['cpu']} ({m['cores']} cores), Python {m['python']}")
    print(f"  update_imu (250 Hz)    : {r['update_imu_us']:8.2f} us/call "
          f"(best of blocks of {r['samples']})")
    print(f"  healthy (250 Hz)       : {r['healthy_us']:8.2f} us/call")
    print(f"  update_gps (10 Hz)     : {r['update_gps_us']:8.2f} us/call "
          f"(median of {r['fixes']} fixes)")
    print(f"  health() (dict)        : {r['health_us']:8.2f} us/call")
    print(f"  first Estimator, sample: {r['first_use_ms']:8.1f} ms (compile or cache load)")


def main() -> None:
    cli(__doc__, run, report)


if __name__ == "__main__":
    main()
