"""MAVLink parser speed: bytes/s of ``hil.link.Link``'s parser on hostile and on valid input.

Three kinds of input, each at three sizes (16 KB, 256 KB, 1 MB), fed in 64 KB reads as a
socket delivers them: random bytes, bytes of 0xFD (every byte a start byte: the worst case
of a re-scanning parser), and valid frames of the simulator and ground links with 10 % of
them corrupted (one byte changed). The parser's cost is linear in its input when the rate of
each kind stays within 2x across the sizes (issue 12); the figure printed as ``ratio`` is the
fastest size's rate over the slowest's. As a reference measured in the same run: pymavlink's
own ``parse_buffer`` on the same valid frames, uncorrupted. Rates are bytes per second of
this process's CPU time (best of ``REPEATS``): the machine is shared, and wall time measures
the neighbours as much as the parser.

Run: ``python bench/bench_parser.py`` (``--small`` for a quick check, ``--json``).
"""

from __future__ import annotations

import os
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ["MAVLINK20"] = "1"
from _common import cli, machine  # noqa: E402

from hil.link import Link  # noqa: E402
from hil.wire import mavlink2  # noqa: E402

SIZES = (16 * 1024, 256 * 1024, 1024 * 1024)
SMALL_SIZES = (2 * 1024, 8 * 1024, 32 * 1024)
READ = 65536
KINDS = ("random", "0xfd", "frames_10pct_corrupt")
REPEATS = 3


def valid_frames(rng: random.Random, size: int) -> list[bytes]:
    """Frames of the messages the links carry (sensor, truth, actuators, telemetry,
    commands), about ``size`` bytes in all."""
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    makers = (
        lambda t: mavlink2.MAVLink_hil_sensor_message(
            t, 0.1, 0.2, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 15.0, 0x1BFF),
        lambda t: mavlink2.MAVLink_hil_actuator_controls_message(
            t, [0.5] * 16, 0, 1),
        lambda t: mavlink2.MAVLink_attitude_message(t % 2**32, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        lambda t: mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        lambda t: mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
    )
    out: list[bytes] = []
    total, t = 0, 0
    while total < size:
        t += 4000
        f = bytes(rng.choice(makers)(t).pack(enc))
        out.append(f)
        total += len(f)
    return out


def make_input(kind: str, size: int, rng: random.Random) -> bytes:
    """``size`` bytes of one kind of input."""
    if kind == "random":
        return rng.randbytes(size)
    if kind == "0xfd":
        return b"\xfd" * size
    frames = valid_frames(rng, size)
    for k in rng.sample(range(len(frames)), len(frames) // 10):
        f = bytearray(frames[k])
        f[rng.randrange(len(f))] ^= 1 + rng.randrange(255)
        frames[k] = bytes(f)
    return b"".join(frames)[:size]


def parse_rate(data: bytes, repeats: int = REPEATS) -> tuple[float, int]:
    """(bytes per CPU second, frames taken) of a fresh Link's parser on ``data`` in 64 KB
    reads, best of ``repeats``."""
    best, frames = 0.0, 0
    for _ in range(repeats):
        link = Link("udpin:127.0.0.1:0", name="bench", validator=None)
        out: list = []
        try:
            t0 = time.process_time()
            for i in range(0, len(data), READ):
                link._feed(data[i : i + READ], out)
            dt = max(time.process_time() - t0, 1e-9)
        finally:
            link.close()
        best, frames = max(best, len(data) / dt), len(out)
    return best, frames


def pymavlink_rate(data: bytes, repeats: int = REPEATS) -> float:
    """bytes per CPU second of pymavlink's ``parse_buffer`` on ``data`` in 64 KB reads (the
    reference), best of ``repeats``."""
    best = 0.0
    for _ in range(repeats):
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        t0 = time.process_time()
        for i in range(0, len(data), READ):
            mav.parse_buffer(data[i : i + READ])
        best = max(best, len(data) / max(time.process_time() - t0, 1e-9))
    return best


def run(small: bool = False) -> dict:
    """Measure and return the figures (``small``: sizes 2, 8 and 32 KB)."""
    sizes = SMALL_SIZES if small else SIZES
    rng = random.Random(12)
    out: dict = {"machine": machine(), "loadavg_before": list(os.getloadavg()),
                 "sizes": list(sizes)}
    for kind in KINDS:
        rates = {}
        for size in sizes:
            rate, frames = parse_rate(make_input(kind, size, rng))
            rates[str(size)] = {"bytes_per_s": rate, "frames": frames}
        values = [v["bytes_per_s"] for v in rates.values()]
        out[kind] = {"by_size": rates, "ratio": max(values) / min(values)}
    clean = b"".join(valid_frames(rng, sizes[1]))
    out["reference_pymavlink_valid_bytes_per_s"] = pymavlink_rate(clean)
    out["link_valid_bytes_per_s"] = parse_rate(clean)[0]
    out["loadavg_after"] = list(os.getloadavg())
    return out


def report(r: dict) -> None:
    """Print the figures."""
    m = r["machine"]
    la = r["loadavg_before"]
    print(f"parser benchmark on {m['cpu']} ({m['cores']} cores), Python {m['python']}, "
          f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")
    for kind in KINDS:
        rows = r[kind]["by_size"]
        cells = "  ".join(f"{int(s) // 1024:>5} KB {v['bytes_per_s']:>13,.0f} B/s"
                          for s, v in rows.items())
        print(f"  {kind:<21} {cells}   ratio {r[kind]['ratio']:.2f} (linear: <= 2)")
    print("  (bytes per CPU second of this process, best of 3)")
    print(f"  valid frames, Link              : {r['link_valid_bytes_per_s']:>13,.0f} B/s")
    print(f"  valid frames, pymavlink (ref.)  : "
          f"{r['reference_pymavlink_valid_bytes_per_s']:>13,.0f} B/s")
    la = r["loadavg_after"]
    print(f"  load average after: {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}")


def main() -> None:
    cli(__doc__, run, report)


if __name__ == "__main__":
    main()
