"""Start-up speed: seconds from a process's start to its first HEARTBEAT, hil-plant and hil-fc
started together as a user starts them, on a cold numba cache (an empty folder) and then warm.

PX4 SITL heartbeats within about 2 s of its start; the target here is the same, whatever the
cache holds (issue 14). The plant's heartbeat is read as its simulator client would (a TCP
connection to its port), hil-fc's on a ground link. As a reference measured in the same run:
a bare interpreter importing ``hil.link`` (numpy and pymavlink, what any process here must
import to speak MAVLink), the part of a start no design of ours removes, and the load average.
The time until the kernels are in (hil-fc ready to arm, the plant streaming) is printed from
the processes' own log lines.

Run: ``python bench/bench_startup.py`` (``--small``: the warm start only; ``--json``).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ["MAVLINK20"] = "1"
from _common import cli, gains_file, machine  # noqa: E402

from hil.wire import mavlink2  # noqa: E402

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent
LIMIT_S = 300.0


def _heartbeats(data: bytes, parser) -> bool:
    return any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or [])


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _floor_s() -> float:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import hil.link"], check=True, cwd=ROOT)
    return time.monotonic() - t0


def start_once(cache: Path, gains: Path, tmp: Path) -> dict:
    """Start both processes on ``cache``; seconds to each first HEARTBEAT and to the kernels."""
    env = dict(os.environ, MAVLINK20="1", NUMBA_CACHE_DIR=str(cache), SAUCER_GAINS=str(gains))
    sim = _free(socket.SOCK_STREAM)
    g = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    g.bind(("127.0.0.1", 0))
    g.settimeout(0.02)
    logs = {n: tmp / f"{n}-{cache.name}-{time.monotonic_ns()}.log" for n in ("plant", "fc")}
    out = {}
    with open(logs["plant"], "w") as pl, open(logs["fc"], "w") as fl:
        t_plant0 = time.monotonic()
        plant = subprocess.Popen([str(BIN / "hil-plant"), "--link", f"tcpin:127.0.0.1:{sim}"],
                                 env=env, stdout=pl, stderr=subprocess.STDOUT, cwd=tmp)
        t_fc0 = time.monotonic()
        fc = subprocess.Popen([str(BIN / "hil-fc"), "--truth", "--sim", f"tcp:127.0.0.1:{sim}",
                               "--gcs", f"udpout:127.0.0.1:{g.getsockname()[1]}"],
                              env=env, stdout=fl, stderr=subprocess.STDOUT, cwd=tmp)
        pp, gp = mavlink2.MAVLink(None), mavlink2.MAVLink(None)
        pp.robust_parsing = gp.robust_parsing = True
        client = None
        try:
            while time.monotonic() - t_plant0 < LIMIT_S and len(out) < 2:
                if "plant_heartbeat_s" not in out:
                    if client is None:
                        try:
                            client = socket.create_connection(("127.0.0.1", sim), timeout=0.05)
                            client.settimeout(0.02)
                        except OSError:
                            client = None
                    if client is not None:
                        try:
                            data = client.recv(65536)
                        except TimeoutError:
                            data = b""
                        if data and _heartbeats(data, pp):
                            out["plant_heartbeat_s"] = time.monotonic() - t_plant0
                            client.close()
                if "fc_heartbeat_s" not in out:
                    try:
                        data = g.recv(65536)
                    except TimeoutError:
                        data = b""
                    if data and _heartbeats(data, gp):
                        out["fc_heartbeat_s"] = time.monotonic() - t_fc0
            end = time.monotonic() + LIMIT_S
            while time.monotonic() < end and not all(
                    "kernels in after" in logs[n].read_text() for n in logs):
                time.sleep(0.2)
        finally:
            for p in (plant, fc):
                p.terminate()
            for p in (plant, fc):
                p.wait(30)
            g.close()
    for name in logs:
        found = re.search(r"kernels in after ([0-9.]+) s", logs[name].read_text())
        out[f"{name}_kernels_s"] = float(found.group(1)) if found else None
    return out


def run(small: bool) -> dict:
    r = {"machine": machine()}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        gains = gains_file(tmp)
        cache = tmp / "numba-cache"
        cache.mkdir()
        if small:  # warm only: the user's own cache (make warm fills it)
            from plant import _jit

            cache = _jit.cache_dir()
        else:
            r["load_before_cold"] = os.getloadavg()[0]
            r["floor_cold_s"] = _floor_s()
            r["cold"] = start_once(cache, gains, tmp)
        r["load_before_warm"] = os.getloadavg()[0]
        r["floor_warm_s"] = _floor_s()
        r["warm"] = start_once(cache, gains, tmp)
    return r


def report(r: dict) -> None:
    print(f"machine: {r['machine']}")
    for kind in ("cold", "warm"):
        if kind not in r:
            continue
        x = r[kind]
        nan = float("nan")
        print(f"{kind:4s} cache: hil-plant HEARTBEAT {x.get('plant_heartbeat_s', nan):.2f} s, "
              f"hil-fc HEARTBEAT {x.get('fc_heartbeat_s', nan):.2f} s after their start "
              f"(target 2 s); kernels in: plant {x['plant_kernels_s']} s, "
              f"fc {x['fc_kernels_s']} s; reference: bare 'import hil.link' "
              f"{r[f'floor_{kind}_s']:.2f} s; load {r[f'load_before_{kind}']:.1f}")


if __name__ == "__main__":
    cli(__doc__.splitlines()[0], run, report)
