"""Security of the ground link: MAVLink 2 signing, the ground-station allow-list, listeners on
loopback unless ``--bind`` says otherwise, and every refusal answered."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from hil.link import Link, listen_url, read_signing_key
from tests.hil_helpers import BIN, free_port, process

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink
KEY = bytes.fromhex("5a" * 16 + "c3" * 16)
OTHER_KEY = bytes(32)
UDP = socket.SOCK_DGRAM


def _sender(port: int, key: bytes | None, sysid: int = 255):
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                   source_component=190)  # fmt: skip
    if key is not None:
        m.setup_signing(key, sign_outgoing=True)
    return m


def _poll(link: Link, seconds: float = 0.3) -> list:
    out, t0 = [], time.monotonic()
    while time.monotonic() - t0 < seconds:
        out += link.poll(0.02)
    return out


# --- the link ---------------------------------------------------------------------------------


def test_signed_link_takes_signed_frames_and_counts_the_others():
    port = free_port(UDP)
    refused = []
    with Link(f"udpin:127.0.0.1:{port}", signing_key=KEY,
              on_invalid=lambda m, why: refused.append((m.get_type(), why))) as link:  # fmt: skip
        good, plain, forger = _sender(port, KEY), _sender(port, None), _sender(port, OTHER_KEY)
        good.mav.heartbeat_send(6, 8, 0, 0, 0)
        plain.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        forger.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        msgs = _poll(link)
        c = link.counters()
        for s in (good, plain, forger):
            s.close()
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and msgs[0].get_signed()
    assert c["drop_unsigned"] == 1 and c["drop_bad_signature"] == 1
    assert refused == [("COMMAND_LONG", "unsigned"), ("COMMAND_LONG", "bad signature")]


def test_replayed_frame_is_refused_and_a_forged_future_timestamp_locks_nobody_out():
    port = free_port(UDP)
    with Link(f"udpin:127.0.0.1:{port}", signing_key=KEY) as link:
        good = _sender(port, KEY)
        raw = socket.socket(socket.AF_INET, UDP)
        frame = MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(good.mav)
        good.mav.signing.timestamp += 1
        raw.sendto(frame, ("127.0.0.1", port))
        raw.sendto(frame, ("127.0.0.1", port))  # replayed: same timestamp
        # a forged frame of the same stream far in the future, with a bad signature
        forged = bytearray(frame)
        forged[-12:-6] = (2**47).to_bytes(6, "little")
        raw.sendto(bytes(forged), ("127.0.0.1", port))
        good.mav.heartbeat_send(6, 8, 0, 0, 0)  # the real station carries on
        msgs = _poll(link)
        c = link.counters()
        good.close()
        raw.close()
    assert len(msgs) == 2, "the first copy and the next genuine frame"
    assert c["drop_bad_signature"] == 2


def test_signed_frames_behind_a_truncated_one_are_taken_once():
    """A bad frame makes the parser re-scan the bytes behind it. The frames it parsed there
    before the re-scan are parsed again: their replay timestamps must not have been taken yet,
    or every good signed frame that shares a read with a corrupt one would be lost."""
    port = free_port(UDP)
    with Link(f"udpin:127.0.0.1:{port}", signing_key=KEY) as link:
        good = _sender(port, KEY)
        hb = [MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(good.mav) for _ in range(4)]
        raw = socket.socket(socket.AF_INET, UDP)
        raw.sendto(hb[0][:20] + hb[1] + hb[2] + hb[0][:9] + hb[3], ("127.0.0.1", port))
        raw.sendto(hb[2], ("127.0.0.1", port))  # a replay is still refused
        msgs = _poll(link)
        c = link.counters()
        good.close()
        raw.close()
    assert len(msgs) == 3, c
    assert c["rx_frames"] == 3 and c["drop_malformed"] == 2 and c["drop_bad_signature"] == 1, c


def test_read_signing_key_raw_or_hex_and_never_quotes_it(tmp_path):
    raw, hexed, bad = tmp_path / "raw.key", tmp_path / "hex.key", tmp_path / "bad.key"
    raw.write_bytes(KEY)
    hexed.write_text(KEY.hex() + "\n")
    bad.write_text("secret-passphrase")
    assert read_signing_key(raw) == KEY == read_signing_key(hexed)
    with pytest.raises(ValueError) as err:
        read_signing_key(bad)
    assert "secret" not in str(err.value)


def test_listeners_bind_loopback_unless_bind_says_otherwise():
    assert listen_url("tcpin::4560") == "tcpin:127.0.0.1:4560"
    assert listen_url("udpin::14550", "0.0.0.0") == "udpin:0.0.0.0:14550"
    assert listen_url("udpin:127.0.0.1:14550") == "udpin:127.0.0.1:14550"
    assert listen_url("udpout:10.0.0.2:14550") == "udpout:10.0.0.2:14550"  # a client
    with pytest.raises(ValueError, match="--bind 0.0.0.0"):
        listen_url("tcpin:0.0.0.0:4560")
    assert listen_url("tcpin:0.0.0.0:4560", "0.0.0.0") == "tcpin:0.0.0.0:4560"


@pytest.mark.parametrize("cmd", [
    ["hil-plant", "--link", "tcpin:0.0.0.0:{port}", "--duration", "1"],
    ["hil-fc", "--sim", "tcpin:0.0.0.0:{port}", "--duration", "1"],
    ["hil-gcs", "monitor", "--connect", "udpin:0.0.0.0:{port}", "--duration", "1",
     "--no-viewer"],
])  # fmt: skip
def test_every_process_refuses_to_listen_beyond_loopback_without_bind(cmd, tmp_path):
    port = free_port()
    args = [str(BIN / cmd[0])] + [a.format(port=port) for a in cmd[1:]]
    if cmd[0] == "hil-gcs":
        args += ["--out", str(tmp_path)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, MAVLINK20="1"))  # fmt: skip
    assert r.returncode == 2, r.stderr[-500:]
    assert "--bind 0.0.0.0" in (r.stderr + r.stdout)


def test_default_listener_is_on_loopback(tmp_path):
    port = free_port()
    with process(["hil-plant", "--link", f"tcpin::{port}", "--duration", "30"],
                 log=tmp_path / "plant.log"):  # fmt: skip
        deadline = time.monotonic() + 60
        tcp = ""
        while time.monotonic() < deadline:
            tcp = Path("/proc/net/tcp").read_text()
            if f":{port:04X} " in tcp:
                break
            time.sleep(0.2)
    assert f"0100007F:{port:04X}" in tcp and f"00000000:{port:04X}" not in tcp


# --- end to end: a signed station commands, an unsigned one is refused -----------------------


class _Gcs:
    def __init__(self, port: int, sysid: int, key: bytes | None) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                            source_component=190)  # fmt: skip
        if key is not None:  # read whatever comes (the forger cannot check the FC's frames)
            self.m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        self.texts: list[str] = []
        self.ready = False

    def pump(self, seconds: float, until=None):
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            m = self.m.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() == "SYS_STATUS":
                self.ready = bool(m.onboard_control_sensors_health & 0x10000000)
            if until is not None and until(m):
                return m
        return None

    def command(self, cmd: int, *params: float):
        p = (list(params) + [0.0] * 7)[:7]
        for _ in range(6):
            self.m.mav.command_long_send(1, 1, cmd, 0, *p)
            ack = self.pump(0.5, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                            and m.target_system == self.m.source_system)
            if ack is not None:
                return ack
        return None


def test_signed_station_commands_while_unsigned_and_unlisted_ones_are_refused(
        tmp_path, paper_gains):  # fmt: skip
    key_file = tmp_path / "ground.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    env = {"SAUCER_GAINS": str(paper_gains[1])}
    port = free_port()
    ports = [free_port(UDP) for _ in range(4)]
    signed, unsigned = _Gcs(ports[0], 255, KEY), _Gcs(ports[1], 254, None)
    forger, stranger = _Gcs(ports[2], 255, OTHER_KEY), _Gcs(ports[3], 42, KEY)
    fc_log = tmp_path / "fc.log"
    fc_args = ["hil-fc", "--sim", f"tcp:127.0.0.1:{port}", "--truth", "--signing-key",
               str(key_file), "--gcs-sysid", "255", "--gcs-sysid", "254", "--log-interval", "1"]
    for p in ports:
        fc_args += ["--gcs", f"udpout:127.0.0.1:{p}"]
    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--duration", "120"], env,
                 tmp_path / "plant.log"), process(fc_args, env, fc_log):  # fmt: skip
        assert signed.pump(30, lambda m: m.get_type() == "HEARTBEAT"), "no heartbeat"
        signed.pump(10, lambda m: signed.ready)
        refused = unsigned.command(400, 1.0)
        forged = forger.command(400, 1.0)
        unlisted = stranger.command(400, 1.0)
        unsigned.m.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 30.0,
                                      MAV.MAV_PARAM_TYPE_REAL32)  # fmt: skip
        echo = unsigned.pump(2, lambda m: m.get_type() == "PARAM_VALUE")
        accepted = signed.command(400, 1.0)
        disarmed = signed.command(400, 0.0)
        for g in (unsigned, forger, stranger):
            g.pump(0.6)
        signed.m.mav.param_request_list_send(1, 1)
        names = set()
        signed.pump(2, lambda m: m.get_type() == "PARAM_VALUE" and names.add(m.param_id)
                    and False)
    assert accepted is not None and accepted.result == MAV.MAV_RESULT_ACCEPTED
    assert disarmed is not None and disarmed.result == MAV.MAV_RESULT_ACCEPTED
    for ack in (refused, forged, unlisted):
        assert ack is not None and ack.result == MAV.MAV_RESULT_DENIED, ack
    assert any("refused: unsigned" in t for t in unsigned.texts), unsigned.texts
    assert any("refused: bad signature" in t for t in forger.texts), forger.texts
    assert any("system 42 not allowed" in t for t in stranger.texts), stranger.texts
    assert echo is not None and math.isclose(echo.param_value, 2.5), "unsigned write refused"
    text = fc_log.read_text()
    assert "drop_unsigned=" in text and "drop_bad_signature=" in text
    for leak in (KEY.hex(), KEY.hex().upper(), repr(KEY)[2:-1]):
        assert leak not in text, "the key appears in the log"
    assert names and not any("KEY" in n or "SIGN" in n for n in names), names


@pytest.fixture(scope="module")
def gains_file(request) -> str:
    """$SAUCER_GAINS if it names a file, else the paper design's gains (the session's)."""
    path = os.environ.get("SAUCER_GAINS")
    if path and Path(path).is_file():
        return path
    return str(request.getfixturevalue("paper_gains")[1])


def test_a_signed_arm_captured_before_an_fc_restart_is_refused_after_it(tmp_path, gains_file):
    """hil-fc keeps its replay timestamps beside the key (written at exit), so a signed frame
    recorded before a restart is a replay after it; the station's new frames still work."""
    key_file = tmp_path / "ground.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    env = {"SAUCER_GAINS": gains_file}
    port, gport = free_port(), free_port(UDP)
    station = _Gcs(gport, 255, KEY)
    fc_args = ["hil-fc", "--sim", f"tcp:127.0.0.1:{port}", "--truth", "--signing-key",
               str(key_file), "--gcs", f"udpout:127.0.0.1:{gport}"]

    def arm_ack(frame: bytes):
        station.m.write(frame)
        return station.pump(2, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400)

    with process(["hil-plant", "--link", f"tcpin:127.0.0.1:{port}", "--duration", "120"], env,
                 tmp_path / "plant.log"):  # fmt: skip
        with process(fc_args, env, tmp_path / "fc1.log"):
            assert station.pump(60, lambda m: m.get_type() == "HEARTBEAT"), "no heartbeat"
            station.pump(20, lambda m: station.ready)
            arm = MAV.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            captured = bytes(arm.pack(station.m.mav))  # what an eavesdropper records
            first = arm_ack(captured)
            disarmed = station.command(400, 0.0)
        state = list(tmp_path.glob("ground.key.*.signing-state.json"))
        station.m.clients.clear()  # answer the new hil-fc only
        with process(fc_args, env, tmp_path / "fc2.log"):
            assert station.pump(60, lambda m: m.get_type() == "HEARTBEAT"), "no heartbeat"
            station.pump(20, lambda m: station.ready)
            replayed = arm_ack(captured)
            armed = station.pump(1.0, lambda m: m.get_type() == "HEARTBEAT"
                                 and m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            fresh = station.command(400, 1.0)  # the station's own new frames are taken
            station.command(400, 0.0)
    assert first is not None and first.result == MAV.MAV_RESULT_ACCEPTED, first
    assert disarmed is not None and disarmed.result == MAV.MAV_RESULT_ACCEPTED
    assert len(state) == 1, "no signing state beside the key"
    assert replayed is not None and replayed.result == MAV.MAV_RESULT_DENIED, replayed
    assert armed is None, "the replayed ARM armed the vehicle"
    assert any("bad signature" in t for t in station.texts), station.texts
    assert fresh is not None and fresh.result == MAV.MAV_RESULT_ACCEPTED, fresh
    assert "signing state of 1 stream(s)" in (tmp_path / "fc2.log").read_text()
