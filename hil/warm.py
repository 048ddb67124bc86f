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
    from hil.fc_process import load_kernels

    load_kernels("hil.warm:warm_law")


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
