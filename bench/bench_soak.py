"""Soak: a long real-time HIL run (plant + FC + ground station on 127.0.0.1), not in CI.

Run: ``python bench/bench_soak.py --minutes 60`` (``--minutes 1`` for a quick check). The
vehicle takes off to 3 m and hovers through the "takeoff" scenario's wind (a 3 m/s step at
20 s, held for the rest of the run). Printed at the end (and written with ``--json FILE``):

* RSS of ``hil-plant`` and ``hil-fc`` after the warm-up (first sample past 30 s, or the first
  sample of a short run) and at the end, growth in MB and MB/hour;
* the real-time factor over the run (plant's own figure) and per sample window (FC sim time
  seen by the ground station / wall time);
* the plant's step jitter over the run (p50, p99, max) and sensor-to-actuator latency;
* the worst roll and pitch in hover, failsafe events, the links' drop counters.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import gains_file, machine  # noqa: E402

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from tests.hil_helpers import free_port, process  # noqa: E402

MAV = mavutil.mavlink


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB), NaN if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


class _Ground:
    def __init__(self, port: int) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                            source_component=190)  # fmt: skip
        self.last_hb = 0.0
        self.boot_s = math.nan
        self.alt = 0.0
        self.worst_att = 0.0
        self.hovering = False
        self.texts: list[str] = []

    def pump(self, seconds: float, until=None):
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now - self.last_hb > 0.2:
                self.last_hb = now
                self.m.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = self.m.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            t = m.get_type()
            if t == "ATTITUDE":
                self.boot_s = m.time_boot_ms / 1000.0
                if self.hovering:
                    att = max(abs(math.degrees(m.roll)), abs(math.degrees(m.pitch)))
                    self.worst_att = max(self.worst_att, att)
            elif t == "GLOBAL_POSITION_INT":
                self.alt = m.relative_alt / 1000.0
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            if until is not None and until(m):
                return m
        return None

    def command(self, cmd: int, *params: float):
        p = (list(params) + [0.0] * 7)[:7]
        for _ in range(10):
            self.m.mav.command_long_send(1, 1, cmd, 0, *p)
            ack = self.pump(0.5, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
            if ack is not None:
                return ack
        return None


def soak(minutes: float, sample_s: float = 10.0) -> dict:
    """Fly ``minutes`` of real time and return the figures."""
    work = Path(tempfile.mkdtemp(prefix="hil-soak-"))
    env = {"SAUCER_GAINS": str(gains_file(work))}
    port, gport = free_port(), free_port(socket.SOCK_DGRAM)
    duration = minutes * 60.0 + 15.0
    stats = work / "plant.json"
    ground = _Ground(gport)
    samples = []
    # entered FC first, so that the plant is stopped first (its stats written) and the FC's
    # end is not counted as a failsafe
    with process(["hil-fc", "--sim", f"tcp:127.0.0.1:{port}", "--gcs",
                  f"udpout:127.0.0.1:{gport}", "--truth", "--log-interval", "60"], env,
                 work / "fc.log") as fc, \
         process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--scenario", "takeoff",
                  "--realtime", "--duration", str(duration), "--stats", str(stats)], env,
                 work / "plant.log") as plant:  # fmt: skip
        try:
            _fly(ground, plant, fc, minutes, sample_s, samples, work)
        finally:
            ground.m.close()
    st = json.loads(stats.read_text()) if stats.exists() else {}
    return _figures(samples, st, ground, minutes, work)


def _fly(ground: _Ground, plant, fc, minutes: float, sample_s: float, samples: list,
         work: Path) -> None:
    if ground.pump(60, lambda m: m.get_type() == "HEARTBEAT") is None:
        raise RuntimeError(f"no heartbeat from hil-fc (logs in {work})")
    ground.m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.0, MAV.MAV_PARAM_TYPE_REAL32)
    ground.m.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 0.0, MAV.MAV_PARAM_TYPE_REAL32)
    for _ in range(60):
        ack = ground.command(400, 1.0)
        if ack is not None and ack.result == 0:
            break
        time.sleep(0.5)
    ack = ground.command(22, *([math.nan] * 7))
    if ack is None or ack.result != 0:
        raise RuntimeError(f"take-off refused: {ack}")
    t0 = time.monotonic()
    while ground.alt < 2.8 and time.monotonic() - t0 < 30:
        ground.pump(0.2)
    ground.hovering = True
    start = time.monotonic()
    while plant.poll() is None and time.monotonic() - start < minutes * 60.0:
        ground.pump(sample_s)
        samples.append({"wall_s": time.monotonic() - start, "sim_s": ground.boot_s,
                        "plant_rss_mb": rss_mb(plant.pid), "fc_rss_mb": rss_mb(fc.pid),
                        "alt_m": ground.alt})  # fmt: skip
        s = samples[-1]
        print(f"  {s['wall_s']:7.0f} s: sim {s['sim_s']:8.1f} s, RSS plant "
              f"{s['plant_rss_mb']:.1f} MB, fc {s['fc_rss_mb']:.1f} MB, alt "
              f"{s['alt_m']:.2f} m", flush=True)  # fmt: skip


def _figures(samples: list[dict], st: dict, ground: _Ground, minutes: float, work: Path):
    if not samples:
        raise RuntimeError(f"no samples (logs in {work})")
    warm = next((s for s in samples if s["wall_s"] >= 30.0), samples[0])
    end = samples[-1]
    hours = max((end["wall_s"] - warm["wall_s"]) / 3600.0, 1e-9)
    windows = [(b["sim_s"] - a["sim_s"]) / (b["wall_s"] - a["wall_s"])
               for a, b in zip(samples, samples[1:], strict=False)
               if b["wall_s"] > a["wall_s"]]  # fmt: skip
    out = {
        "machine": machine(),
        "minutes": minutes,
        "rss_mb": {
            name: {"after_warmup": warm[k], "end": end[k], "growth": end[k] - warm[k],
                   "growth_per_hour": (end[k] - warm[k]) / hours}  # fmt: skip
            for name, k in (("plant", "plant_rss_mb"), ("fc", "fc_rss_mb"))
        },
        "real_time_factor": st.get("real_time_factor"),
        "rtf_windows": {"min": min(windows, default=math.nan),
                        "max": max(windows, default=math.nan)},  # fmt: skip
        "jitter_us": st.get("jitter_us"),
        "latency_us": st.get("sensor_to_actuator_latency_us"),
        "worst_hover_attitude_deg": ground.worst_att,
        "failsafe_events": st.get("failsafe_events"),
        "link_drops": {k: v for k, v in st.get("link", {}).items() if k.startswith("drop_") and v},
        "logs": str(work),
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="real-time minutes (60)")
    ap.add_argument("--sample", type=float, default=10.0, help="sample period (s)")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    fig = soak(a.minutes, a.sample)
    r = fig["rss_mb"]
    j = fig["jitter_us"] or {}
    print(f"soak {a.minutes:g} min: RSS plant {r['plant']['after_warmup']:.1f} -> "
          f"{r['plant']['end']:.1f} MB ({r['plant']['growth_per_hour']:+.1f} MB/h), fc "
          f"{r['fc']['after_warmup']:.1f} -> {r['fc']['end']:.1f} MB "
          f"({r['fc']['growth_per_hour']:+.1f} MB/h)")
    print(f"  real-time factor {fig['real_time_factor']:.4f} (windows "
          f"{fig['rtf_windows']['min']:.3f}..{fig['rtf_windows']['max']:.3f}); jitter p50 "
          f"{j.get('p50', math.nan):.0f} us, p99 {j.get('p99', math.nan):.0f} us, max "
          f"{j.get('max', math.nan):.0f} us; worst hover attitude "
          f"{fig['worst_hover_attitude_deg']:.2f} deg; failsafes "
          f"{len(fig['failsafe_events'] or [])}; drops {fig['link_drops']}")
    if a.json:
        Path(a.json).write_text(json.dumps(fig, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
