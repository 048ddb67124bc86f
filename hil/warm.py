"""``python -m hil.warm`` (``make warm``): compile both processes' numba kernels into the cache
once per source (hil/startup.py marks them warm)."""

from __future__ import annotations

import time

from hil.startup import COLD_LOAD_S, is_warm, mark_warm
from plant import _jit


def _warm_plant() -> None:
    """Build a plant server on the paper vehicle (its warm-up flies the kernels), no link."""
    from hil.plant_process import load_kernels

    load_kernels()


def warm_law() -> object:
    """The project's control law on placeholder gains (zero feedback, mid throttle): the same
    compiled kernel as any gains file's, for ``python -m hil.warm`` (no gains file needed)."""
    import numpy as np

    from controller.design import make_law

    return make_law({"K": np.zeros((3, 9)), "trim": {"u": [0.5, 0, 0, 0]}})


def _warm_fc() -> None:
    """hil-fc's start-up path, then the flight computer's other entry points (step on an IMU
    vector, sense and control apart: a step with a scenario command) on truth and on the
    estimator, so that no two test workers compile them at once."""
    from types import SimpleNamespace

    import numpy as np

    from controller.flight_computer import FlightComputer
    from hil.fc_process import load_kernels
    from plant.signals import Target

    load_kernels("hil.warm:warm_law")
    for source in ("truth", "estimator"):
        fc = FlightComputer(warm_law(), source=source)
        imu = np.concatenate([[0.0], np.zeros(12)])
        fc.update_truth(SimpleNamespace(time_s=0.0, pos_ned=np.zeros(3), vel_ned=np.zeros(3),
                                        quat=np.array([1.0, 0.0, 0.0, 0.0]),
                                        rates=np.zeros(3)))
        fc.step(imu, Target())
        fc.sense(imu)
        fc.control(Target())


def _warm_sim() -> None:
    """The closed loop of sim/ (hil-sim, campaigns, the parity test): a fraction of a second of
    the paper scenario (hover start) and of the take-off scenario (ground start, the flight
    modes between compiled steps), serial and batched (the campaign's parallel kernel), on each
    estimate source; so that no test compiles it, and no two test workers compile the same
    kernel at once."""
    from plant.params import load_params
    from plant.scenario import load_scenario
    from sim.offline import fly, largest_gust

    law = warm_law()
    params = load_params()
    for name in ("paper", "takeoff"):
        s = load_scenario(name).with_(duration=0.2)
        for estimate in ("estimator", "truth", "truth-noise"):
            fly(s, params, law, estimate=estimate)
    largest_gust(load_scenario("paper").with_(duration=0.2), params, law, hi=0.5, step=0.25)


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.warm``: compile the processes' and the closed loop's kernels into the
    cache now."""
    del argv
    for process, warm in (("hil-plant", _warm_plant), ("hil-fc", _warm_fc),
                          ("hil-sim", _warm_sim)):
        if is_warm(process):
            print(f"{process}: kernels already in {_jit.cache_dir()}", flush=True)
            continue
        lo, hi = COLD_LOAD_S[process]
        print(f"{process}: compiling the numba kernels once (about {lo}-{hi} s) into "
              f"{_jit.cache_dir()} ...", flush=True)
        t0 = time.monotonic()
        warm()
        mark_warm(process)
        print(f"{process}: kernels compiled in {time.monotonic() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
