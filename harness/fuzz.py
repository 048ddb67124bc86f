"""Fuzz every MAVLink receiver of the bench: ``python -m harness.fuzz --frames N`` (``make fuzz``).

Each receiver is the real object with its real decode, validate and apply path, fed in-process
(the bulk: fast) and then over a real socket on 127.0.0.1 (``--socket-frames``):

==================  ============================================================================
receiver            path
==================  ============================================================================
``plant-sim``       :class:`hil.link.Link` -> :meth:`PlantServer._take` (HIL_ACTUATOR_CONTROLS),
                    physics advanced every few frames
``fc-sim``          Link -> :meth:`FlightController.handle_sim` (HIL_SENSOR, HIL_GPS,
                    HIL_STATE_QUATERNION), estimator, state machine and control law, armed and
                    flying
``fc-ground``       Link -> :meth:`Autopilot.step` (commands, parameters, missions), vehicle
                    flying
``fc-ground-signed`` the same with a MAVLink 2 signing key and a ground-station allow-list
``station``         Link (no validator) -> ``.tlog`` writer -> Rerun mapper, as ``hil-gcs monitor``
==================  ============================================================================

Frames come from a seeded generator (``--seed``): valid frames, random bytes, valid frames with
bits flipped, truncated, with a wrong CRC, with NaN/+-Inf/huge/negative values in every field
(re-encoded with a good CRC), unknown message ids, wrong system/component ids, MAVLink 1
frames, timestamps jumping back and forward, floods (bursts of frames in one read), and for the
signed link unsigned, badly signed and replayed frames. Each frame is time-boxed
(``--hang-s``, SIGALRM): longer is a hang. After each frame the receiver's invariants are
checked (commands in range, state finite, parameters in range, nothing unsigned accepted).

Printed per receiver: frames sent, accepted, rejected by reason (the link's counters), crashes,
hangs, invariant violations and whether the vehicle state stayed finite. Exit status 1 if any
crash, hang or violation.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import random
import signal
import socket
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

import numpy as np  # noqa: E402

from hil.wire import FIELDS_ALL, mavlink2, validate_command  # noqa: E402

__all__ = ["FrameGenerator", "Report", "RECEIVERS", "run_receiver", "main"]

M = mavlink2
HOME = (47.397742, 8.545594, 488.0)  # PX4's default home (deg, deg, m)
GCS_SYSID = 255
SIGNING_KEY = bytes(range(1, 33))  # the fuzzer's own key (not a secret)
# The signing clock of the generator and of a signed receiver (10 us since 2015: 2026-01-01).
# A fixed one, not the wall clock, so that the same seed gives the same bytes: the timestamps
# and signatures are in every frame, and where a re-scan after a bad frame resynchronises
# depends on them.
SIGNING_EPOCH = (1_767_225_600 - 1_420_070_400) * 100_000

SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e30, -1e30, 0.0, -0.0,
                  -1.0, 1e-45, 65535.0, -1e6)  # fmt: skip
INT_RANGES = {
    "uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
}  # fmt: skip

CATEGORIES = {  # weight of each kind of frame
    "valid": 30, "random_bytes": 6, "bitflip": 12, "truncated": 7, "bad_crc": 6,
    "bad_values": 16, "unknown_id": 4, "wrong_ids": 5, "mavlink1": 3, "time_jump": 5,
    "other_message": 4, "flood": 2,
}  # fmt: skip
SIGNED_CATEGORIES = {"unsigned": 10, "bad_signature": 8, "replayed": 5}


class FrameTimeout(BaseException):
    """Raised by SIGALRM inside a frame that took longer than the time box (a hang)."""


# ---------------------------------------------------------------------------------------------
# frame generation


def _random_value(rng: random.Random, ftype: str, current: Any) -> Any:
    if isinstance(current, list):
        return [_random_value(rng, ftype, v) for v in current]
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL_FLOATS) if rng.random() < 0.8 else rng.uniform(-1e6, 1e6)
    if ftype == "char":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 60)))
    lo, hi = INT_RANGES.get(ftype, (0, 255))
    return rng.choice((lo, hi, 0, 1, hi // 2, rng.randint(lo, hi)))


class FrameGenerator:
    """Seeded frames for one receiver.

    Parameters
    ----------
    rng : random.Random
        The source of randomness (seeded by the caller).
    valid : callable
        ``valid(rng, t_usec) -> message``: a well-formed message of the receiver's protocol.
    src : (int, int)
        System and component id of the well-behaved sender.
    signing_key : bytes, optional
        Sign the valid frames (and add unsigned, badly signed and replayed ones), with
        timestamps counting up from :data:`SIGNING_EPOCH`.
    """

    def __init__(self, rng: random.Random, valid, src: tuple[int, int],
                 signing_key: bytes | None = None) -> None:  # fmt: skip
        self.rng = rng
        self.valid = valid
        self.t_usec = 1_000_000
        self.enc = self._encoder(*src, signing_key)
        self.plain = self._encoder(*src, None)
        self.forger = self._encoder(*src, bytes(rng.randrange(256) for _ in range(32)))
        self.signing = signing_key is not None
        cats = dict(CATEGORIES)
        if self.signing:
            cats.update(SIGNED_CATEGORIES)
        self.names = list(cats)
        self.weights = list(cats.values())
        self._recent: list[bytes] = []
        self.valid_signed_commands = 0  # frames a signed receiver may act on (upper bound)
        self.others = [c for c in M.mavlink_map.values() if c.id < 10000]

    @staticmethod
    def _encoder(sysid: int, compid: int, key: bytes | None):
        mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            mav.signing.timestamp = SIGNING_EPOCH
        return mav

    def _pack(self, msg: Any, mav=None, mavlink1: bool = False) -> bytes:
        mav = mav or self.enc
        buf = msg.pack(mav, force_mavlink1=mavlink1)
        mav.seq = (mav.seq + 1) % 256
        if self.signing and mav is self.enc and msg.get_type() in _ACTED_ON:
            self.valid_signed_commands += 1  # an upper bound of what may be acted on
        return bytes(buf)

    def _next_valid(self) -> Any:
        self.t_usec += 4000
        return self.valid(self.rng, self.t_usec)

    def _valid_frame(self) -> bytes:
        msg = self._next_valid()
        buf = self._pack(msg)
        self._recent = (self._recent + [buf])[-32:]
        return buf

    def next(self) -> tuple[str, bytes, int]:
        """(category, bytes, number of frames in them)."""
        rng = self.rng
        cat = rng.choices(self.names, self.weights)[0]
        try:
            return cat, *self._make(cat)
        except (OverflowError, ValueError, TypeError, AttributeError, KeyError) as exc:
            # A field value struct cannot pack at all (not wire-representable): send random bytes.
            return "random_bytes", rng.randbytes(8 + len(str(exc)) % 40), 1

    def _make(self, cat: str) -> tuple[bytes, int]:
        rng = self.rng
        if cat == "valid":
            return self._valid_frame(), 1
        if cat == "random_bytes":
            data = bytearray(rng.randbytes(rng.randrange(1, 300)))
            if rng.random() < 0.5:  # start with a magic byte, so the parser tries a frame
                data[0] = rng.choice((0xFD, 0xFE))
            return bytes(data), 1
        if cat == "bitflip":
            buf = bytearray(self._pack(self._next_valid()))
            for _ in range(rng.choice((1, 1, 1, 2, 3, 8))):
                i = rng.randrange(len(buf))
                buf[i] ^= 1 << rng.randrange(8)
            return bytes(buf), 1
        if cat == "truncated":
            buf = self._pack(self._next_valid())
            return buf[: rng.randrange(1, len(buf))], 1
        if cat == "bad_crc":
            buf = bytearray(self._pack(self._next_valid()))
            crc_at = len(buf) - (13 if buf[0] == 0xFD and buf[2] & 1 else 0) - rng.choice((1, 2))
            buf[crc_at] ^= rng.randrange(1, 256)
            return bytes(buf), 1
        if cat == "bad_values":
            msg = self._next_valid()
            names = list(msg.fieldnames)
            types = dict(zip(msg.fieldnames, msg.fieldtypes, strict=True))
            for name in rng.sample(names, rng.randrange(1, len(names) + 1)):
                setattr(msg, name, _random_value(rng, types[name], getattr(msg, name)))
            return self._pack(msg), 1
        if cat == "unknown_id":
            buf = bytearray(self._pack(self._next_valid()))
            if buf[0] == 0xFD:
                msg_id = rng.choice((rng.randrange(300, 9000), rng.randrange(2**24)))
                buf[7:10] = msg_id.to_bytes(3, "little")
            return bytes(buf), 1
        if cat == "wrong_ids":
            mav = self._encoder(rng.randrange(256), rng.randrange(256), None)
            msg = self._next_valid()
            for name in ("target_system", "target_component"):
                if hasattr(msg, name) and rng.random() < 0.5:
                    setattr(msg, name, rng.randrange(256))
            return self._pack(msg, mav), 1
        if cat == "mavlink1":
            msg = self._next_valid()
            if msg.id > 255:
                return self._pack(msg), 1
            return self._pack(msg, self.plain, mavlink1=True), 1
        if cat == "time_jump":
            jump = rng.choice((-10**9, -10**6, -4000, -1, 10**6, 10**9, 10**12, 2**62))
            self.t_usec = max(0, min(2**63, self.t_usec + jump))
            return self._valid_frame(), 1
        if cat == "other_message":
            cls = rng.choice(self.others)
            args = [_random_value(rng, t, [0] * n if n else 0)
                    for t, n in zip(cls.fieldtypes, _lengths(cls), strict=True)]  # fmt: skip
            msg = cls(*args)
            return self._pack(msg), 1
        if cat == "flood":
            n = rng.randrange(20, 200)
            return b"".join(self._valid_frame() for _ in range(n)), n
        if cat == "unsigned":
            return self._pack(self._next_valid(), self.plain), 1
        if cat == "bad_signature":
            if rng.random() < 0.5:
                return self._pack(self._next_valid(), self.forger), 1
            buf = bytearray(self._valid_frame())  # counted as valid: an upper bound
            buf[-rng.randrange(1, 7)] ^= rng.randrange(1, 256)
            return bytes(buf), 1
        if cat == "replayed":
            if not self._recent:
                return self._valid_frame(), 1
            return rng.choice(self._recent), 1
        raise KeyError(cat)


_ACTED_ON = ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "PARAM_REQUEST_READ",
             "PARAM_REQUEST_LIST")


def _lengths(cls) -> list[int]:
    by_name = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [by_name[n] if cls.fieldtypes[i] != "char" else 0
            for i, n in enumerate(cls.fieldnames)]  # fmt: skip


# ---------------------------------------------------------------------------------------------
# valid frames of each protocol


def _valid_actuators(rng: random.Random, t: int) -> Any:
    if rng.random() < 0.05:
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    controls = [rng.uniform(0.3, 0.7)] + [rng.uniform(-1, 1) for _ in range(3)] + [0.0] * 12
    return M.MAVLink_hil_actuator_controls_message(t, controls, 128 if rng.random() < 0.9 else 0,
                                                   rng.choice((0, 1)))  # fmt: skip


def _valid_sim(rng: random.Random, t: int) -> Any:
    r = rng.random()
    lat, lon, alt = HOME
    if r < 0.7:
        n = lambda s: rng.gauss(0.0, s)  # noqa: E731
        return M.MAVLink_hil_sensor_message(
            t, n(0.1), n(0.1), -9.81 + n(0.1), n(0.01), n(0.01), n(0.01), 0.21, 0.01, 0.42,
            955.0 + n(0.1), 0.0, alt + n(0.1), 20.0, FIELDS_ALL, 0)  # fmt: skip
    if r < 0.8:
        return M.MAVLink_hil_gps_message(t, 3, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                         80, 120, 0, 0, 0, 0, 65535, 12, 0)  # fmt: skip
    if r < 0.98:
        return M.MAVLink_hil_state_quaternion_message(
            t, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(lat * 1e7), int(lon * 1e7),
            int(alt * 1000), 0, 0, 0, 0, 0, 0, 0, -1000)  # fmt: skip
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


_COMMANDS = (400, 22, 21, 17, 176, 511, 510, 512, 520, 410, 246, 300, 183, 0, 65535)
_PARAM_NAMES = (b"MIS_TAKEOFF_ALT", b"COM_DL_LOSS_T", b"COM_DLL_HOLD_T", b"MPC_LAND_SPEED",
                b"COM_DISARM_LAND", b"NO_SUCH_PARAM", b"", b"\xff\xfe")  # fmt: skip


def _valid_ground(rng: random.Random, t: int) -> Any:
    r = rng.random()
    nan = math.nan
    if r < 0.25:
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    if r < 0.6:
        cmd = rng.choice(_COMMANDS)
        p = [rng.choice((0.0, 1.0, nan, 4.0, 3.0, 129.0, 33.0, 242.0, 1e5, -1.0))
             for _ in range(7)]  # fmt: skip
        if cmd == 22 and rng.random() < 0.5:
            p = [nan] * 7
        return M.MAVLink_command_long_message(1, 1, cmd, 0, *p)
    if r < 0.7:
        return M.MAVLink_command_int_message(
            1, 1, rng.choice((0, 3, 5, 6)), rng.choice(_COMMANDS), 0, 0, 0.0, 0.0, 0.0, 0.0,
            int(HOME[0] * 1e7), int(HOME[1] * 1e7), rng.uniform(0, 600))  # fmt: skip
    if r < 0.85:
        return M.MAVLink_param_set_message(1, 1, rng.choice(_PARAM_NAMES),
                                           rng.choice((1.0, 3.0, 20.0, 500.0, -1.0)),
                                           rng.choice((9, 9, 9, 6)))  # fmt: skip
    if r < 0.9:
        return M.MAVLink_param_request_read_message(1, 1, rng.choice(_PARAM_NAMES),
                                                    rng.choice((-1, 0, 3, 1000)))  # fmt: skip
    if r < 0.92:
        return M.MAVLink_param_request_list_message(1, 1)
    if r < 0.96:
        return M.MAVLink_mission_count_message(1, 1, rng.randrange(0, 5), 0)
    return M.MAVLink_mission_item_int_message(
        1, 1, rng.randrange(5), 3, 16, 0, 1, 0.0, 1.0, 0.0, nan, int(HOME[0] * 1e7),
        int(HOME[1] * 1e7), 5.0, 0)  # fmt: skip


def _valid_telemetry(rng: random.Random, t: int) -> Any:
    ms = (t // 1000) & 0xFFFFFFFF
    r = rng.random()
    lat, lon, alt = HOME
    if r < 0.3:
        return M.MAVLink_attitude_message(ms, rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2),
                                          rng.uniform(-3, 3), 0.0, 0.0, 0.0)  # fmt: skip
    if r < 0.4:
        return M.MAVLink_attitude_quaternion_message(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if r < 0.5:
        return M.MAVLink_local_position_ned_message(ms, rng.uniform(-5, 5), 0.0, -3.0, 0, 0, 0)
    if r < 0.6:
        return M.MAVLink_global_position_int_message(ms, int(lat * 1e7), int(lon * 1e7),
                                                     int(alt * 1000), 3000, 0, 0, 0, 9000)
    if r < 0.7:
        return M.MAVLink_servo_output_raw_message(t & 0xFFFFFFFF, 0, 1600, 1500, 1500, 1500,
                                                  0, 0, 0, 0)  # fmt: skip
    if r < 0.78:
        return M.MAVLink_attitude_target_message(ms, 0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.6)
    if r < 0.84:
        return M.MAVLink_position_target_local_ned_message(ms, 1, 0, 0.0, 0.0, -3.0, 0, 0, 0,
                                                           0, 0, 0, 0.0, 0.0)  # fmt: skip
    if r < 0.9:
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 217,
                                           (4 << 16) | (3 << 24), 4, 3)  # fmt: skip
    if r < 0.94:
        return M.MAVLink_statustext_message(4, b"fuzz status text")
    if r < 0.97:
        return M.MAVLink_hil_actuator_controls_message(t, [0.5, 0, 0, 0] + [0.0] * 12, 128, 1)
    return M.MAVLink_sys_status_message(0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)


# ---------------------------------------------------------------------------------------------
# receivers


def _drop_counts(counters: dict[str, int]) -> dict[str, int]:
    return {k[5:]: v for k, v in counters.items() if k.startswith("drop_") and v}


class Receiver:
    """One receiver: ``link`` (a :class:`hil.link.Link`), ``apply(msgs, now)``, ``check()``."""

    name = ""
    src = (1, 1)
    valid = staticmethod(_valid_ground)
    socket_url = ""  # how the receiver listens or connects in the socket run ({port})
    signing_key: bytes | None = None
    share = 1  # gets frames // share (a slow receiver gets fewer)

    def __init__(self, url: str, workdir: Path) -> None:
        self.workdir = workdir
        self.frames = 0

    def feed(self, data: bytes, now: float) -> None:
        """Decode and apply ``data`` as if it had just been read from the transport."""
        out: list[Any] = []
        self.link._feed(data, out)
        self.apply(out, now)

    def pump(self, now: float) -> None:
        """Socket run: read what the transport has and apply it."""
        self.apply(self.link.poll(0.001), now)

    def apply(self, msgs: list[Any], now: float) -> None:
        raise NotImplementedError

    def check(self) -> str | None:
        """An invariant that does not hold now, or None."""
        return None

    def state_finite(self) -> bool | None:
        return None

    def extra(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        self.link.close()


class PlantSim(Receiver):
    name = "plant-sim"
    src = (1, 1)
    valid = staticmethod(_valid_actuators)
    socket_url = "tcpin:127.0.0.1:{port}"

    def __init__(self, url: str, workdir: Path) -> None:
        from hil.link import Link
        from hil.plant_process import PlantServer
        from plant.params import load_params
        from plant.scenario import load_scenario

        super().__init__(url, workdir)
        self.link = Link(url, source_system=1, source_component=51, name=self.name)
        self.server = PlantServer(self.link, load_scenario("takeoff"), load_params())
        self.server._sent_usec = 0
        self.server._sent_wall = time.perf_counter()
        self.bad_state = False

    def apply(self, msgs: list[Any], now: float) -> None:
        self.server._take(msgs)
        self.frames += 1
        if self.frames % 16 == 0:
            try:
                self.server.advance()
            except RuntimeError:
                self.bad_state = True
                raise
            if abs(self.server.sim.x[2]) > 500.0 or self.frames % 4096 == 0:
                self.server.sim.x[:] = self._x0  # keep the vehicle near the ground

    @property
    def _x0(self) -> np.ndarray:
        from plant.trim import resting_state

        if not hasattr(self, "_rest"):
            self._rest = resting_state(self.server.params)
        return self._rest

    def check(self) -> str | None:
        reason = validate_command(self.server.cmd)
        if reason is not None:
            return f"plant took a bad command: {reason}"
        if not np.isfinite(self.server.sim.x).all():
            return "plant state not finite"
        return None

    def state_finite(self) -> bool:
        return bool(np.isfinite(self.server.sim.x).all()) and not self.bad_state

    def extra(self) -> dict[str, Any]:
        return {"commands_applied": self.server.stats.commands_applied}


def _law() -> Any:
    from controller.loader import make_law

    path = os.environ.get("SAUCER_GAINS")
    if not path:
        cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "saucer-hil"
        path = str(cache / "fuzz_gains.json")
    return make_law(path)


class FcSim(Receiver):
    """The FC with ``--truth`` (HIL_STATE_QUATERNION is the estimate, as in the bench's tests)."""

    name = "fc-sim"
    src = (1, 51)
    valid = staticmethod(_valid_sim)
    socket_url = "tcp:127.0.0.1:{port}"
    estimator: str | None = None

    def __init__(self, url: str, workdir: Path) -> None:
        from hil.fc_process import FlightController, load_factory

        super().__init__(url, workdir)
        est = load_factory(self.estimator)() if self.estimator else None
        self.fc = FlightController(_law(), sim_url=url, gcs_urls=[], estimator=est)
        self.link = self.fc.sim

    def apply(self, msgs: list[Any], now: float) -> None:
        fc = self.fc
        fc.handle_sim(msgs, now)
        fc.check_sim(now)
        fc.autopilot.step(now)
        self.frames += 1
        ap = fc.autopilot
        if self.frames % 20 == 0 and not ap.sm.armed and ap.ready(now):
            status = ap.status(now)
            ap.sm.arm(status)
            ap.sm.takeoff(status, 3.0)

    def check(self) -> str | None:
        cmd = self.fc._last_cmd
        if cmd is not None and validate_command(cmd) is not None:
            return f"FC sent a bad command: {validate_command(cmd)}"
        e = self.fc.autopilot.estimate
        if e is not None and not all(np.isfinite(a).all() for a in
                                     (e.pos_ned, e.vel_ned, e.quat, e.rates)):  # fmt: skip
            return "FC estimate not finite"
        if not math.isfinite(self.fc.autopilot.sim_time_s):
            return "FC sim time not finite"
        return None

    def state_finite(self) -> bool:
        return self.check() is None

    def extra(self) -> dict[str, Any]:
        return {"armed_steps": self.fc.law.counts["steps"], **self.fc.counts}


class FcSimEstimator(FcSim):
    """The FC with its default estimator (HIL_SENSOR and HIL_GPS into the filter); it gets
    ``frames // 10`` (chosen when the filter took about 1 ms a sample; hil-fc's loop now
    measures about 40 us, so this share could grow)."""

    name = "fc-sim-estimator"
    estimator = "controller.estimator:make_estimator"
    share = 10


class FcGround(Receiver):
    name = "fc-ground"
    src = (GCS_SYSID, 190)
    valid = staticmethod(_valid_ground)
    socket_url = "udpout:127.0.0.1:{port}"

    def __init__(self, url: str, workdir: Path) -> None:
        from hil.autopilot.autopilot import Autopilot, Estimate
        from plant.geodesy import Home

        super().__init__(url, workdir)
        sysids = [GCS_SYSID] if self.signing_key is not None else None
        self.ap = Autopilot([url], signing_key=self.signing_key, gcs_sysids=sysids)
        self.link = self.ap.links[0].link
        self.ap.set_origin(Home(*HOME))
        self._estimate = Estimate
        self.t = 0.0

    def apply(self, msgs: list[Any], now: float) -> None:
        ap = self.ap
        self.t += 0.004
        alt = 3.0 if ap.sm.state.in_air else 0.0
        ap.health.imu(now, FIELDS_ALL)
        ap.health.gps(now, 3)
        ap.update_vehicle(self.t, self._estimate(self.t, np.array([0.0, 0.0, -alt]),
                                                 np.zeros(3), np.array([1.0, 0, 0, 0]),
                                                 np.zeros(3)), True)  # fmt: skip
        ap.update_state_machine(now)
        ap.step(now)  # polls the link: the real path of commands into the autopilot
        self.frames += 1

    def feed(self, data: bytes, now: float) -> None:
        link = self.link
        if not hasattr(self, "_pending"):
            self._pending = b""
            link._read_available = lambda out: link._feed(self._take_pending(), out)
        self._pending = data
        self.apply([], now)

    def _take_pending(self) -> bytes:
        data, self._pending = self._pending, b""
        return data

    def pump(self, now: float) -> None:
        self.apply([], now)

    def check(self) -> str | None:
        reg = self.ap.params
        for name in reg.names():
            reason = reg.check(name, reg.get(name))
            if reason is not None:
                return f"parameter out of range: {reason}"
        target = self.ap.sm.target()
        if target is not None and not np.isfinite(target.pos_ned).all():
            return "target not finite"
        return None

    def state_finite(self) -> bool:
        return self.check() is None

    def extra(self) -> dict[str, Any]:
        return {k: v for k, v in self.ap.counts.items() if v}


class FcGroundSigned(FcGround):
    name = "fc-ground-signed"
    signing_key = SIGNING_KEY

    def check(self) -> str | None:
        handled = self.ap.counts["commands"] + self.ap.counts["params"]
        allowed = self.gen.valid_signed_commands + self._socket_slack
        if handled > allowed:
            return f"{handled} commands handled, only {allowed} were validly signed"
        return super().check()

    _socket_slack = 0
    gen: FrameGenerator


class Station(Receiver):
    name = "station"
    src = (1, 1)
    valid = staticmethod(_valid_telemetry)
    socket_url = "udpin:127.0.0.1:{port}"

    def __init__(self, url: str, workdir: Path) -> None:
        from ground_station.rerun_view import TelemetryMapper, open_recording
        from ground_station.tlog import TlogWriter
        from hil.link import Link

        super().__init__(url, workdir)
        self.link = Link(url, source_system=255, source_component=190, validator=None,
                         name=self.name)  # fmt: skip
        self.tlog = workdir / f"{self.name}-{id(self)}.tlog"
        self.writer = TlogWriter(self.tlog)
        self.rec = open_recording(rrd=workdir / f"{self.name}-{id(self)}.rrd")
        self.mapper = TelemetryMapper(self.rec)

    def apply(self, msgs: list[Any], now: float) -> None:
        t = time.time()
        for msg in msgs:
            frame = msg.get_msgbuf()
            if frame:
                self.writer.write(frame, int(t * 1e6))
                self.mapper.log(msg, t)
        self.writer.poll()
        self.mapper.tick(t)
        self.frames += 1

    def close(self) -> None:
        super().close()
        self.writer.close()
        self.rec.flush()
        self.rec.disconnect()

    def extra(self) -> dict[str, Any]:
        from ground_station.tlog import TlogContents, iter_records

        contents = TlogContents()
        n = sum(1 for _ in iter_records(self.tlog, contents))
        return {"tlog_records": self.writer.records, "tlog_read_back": n,
                "tlog_trailing_bytes": contents.trailing_bytes,
                "mapper_corrupt": self.mapper.decode_errors}  # fmt: skip

    def check_tlog(self) -> str | None:
        info = self.extra()
        if info["tlog_read_back"] != info["tlog_records"] or info["tlog_trailing_bytes"]:
            return f"tlog not readable back: {info}"
        return None


RECEIVERS: dict[str, type[Receiver]] = {
    r.name: r for r in (PlantSim, FcSim, FcSimEstimator, FcGround, FcGroundSigned, Station)
}


# ---------------------------------------------------------------------------------------------
# running


@dataclass
class Report:
    """What one receiver went through (printed by :func:`main`)."""

    receiver: str
    mode: str
    frames: int = 0
    chunks: int = 0
    by_category: dict[str, int] = field(default_factory=dict)
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    garbage_bytes: int = 0
    crashes: int = 0
    hangs: int = 0
    violations: int = 0
    examples: list[str] = field(default_factory=list)
    state_finite: bool | None = None
    max_frame_ms: float = 0.0
    elapsed_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not (self.crashes or self.hangs or self.violations or self.state_finite is False)

    def lines(self) -> list[str]:
        rej = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        fin = {True: "yes", False: "NO", None: "n/a"}[self.state_finite]
        out = [
            f"{self.receiver} ({self.mode}): {self.frames} frames in {self.chunks} reads, "
            f"{self.elapsed_s:.1f} s ({self.frames / max(self.elapsed_s, 1e-9):.0f} frames/s)",
            f"  accepted {self.accepted}; rejected by reason: {rej}; "
            f"garbage bytes {self.garbage_bytes}",
            f"  crashes {self.crashes}, hangs {self.hangs}, invariant violations "
            f"{self.violations}, vehicle state finite: {fin}, slowest frame "
            f"{self.max_frame_ms:.1f} ms",
        ]
        if self.extra:
            out.append("  " + ", ".join(f"{k} {v}" for k, v in self.extra.items()))
        out += [f"  ! {e}" for e in self.examples[:5]]
        return out


def _on_alarm(_signum: int, _frame: Any) -> None:
    raise FrameTimeout()


def _disarm_timers() -> None:
    signal.setitimer(signal.ITIMER_PROF, 0)
    signal.setitimer(signal.ITIMER_REAL, 0)


class _SocketFeeder:
    """The fuzzer's end of a real socket towards one receiver."""

    def __init__(self, rcv_cls: type[Receiver]) -> None:
        self.kind = rcv_cls.socket_url.split(":")[0]
        stream = self.kind in ("tcp", "tcpin")
        self.port = _free_port(socket.SOCK_STREAM if stream else socket.SOCK_DGRAM)
        self.url = rcv_cls.socket_url.format(port=self.port)
        self.server: socket.socket | None = None
        self.sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        if self.kind == "tcp":  # the receiver connects to us
            self.server = socket.socket()
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind(("127.0.0.1", self.port))
            self.server.listen(1)
        elif self.kind == "udpout":  # the receiver sends to us first
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", self.port))
            self.sock.setblocking(False)

    def connect(self, rcv: Receiver) -> None:
        deadline = time.monotonic() + 5.0
        if self.kind == "tcpin":
            self.sock = socket.create_connection(("127.0.0.1", self.port), timeout=5)
            while not rcv.link.connected and time.monotonic() < deadline:
                rcv.link.poll(0.01)
        elif self.kind == "tcp":
            self.server.settimeout(0.05)
            while self.sock is None and time.monotonic() < deadline:
                rcv.link.poll(0.01)
                with contextlib.suppress(TimeoutError):
                    self.sock, _ = self.server.accept()
        elif self.kind == "udpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.peer = ("127.0.0.1", self.port)
        else:  # udpout: learn the receiver's address from what it sends
            from hil.wire import mavlink2 as m

            while self.peer is None and time.monotonic() < deadline:
                rcv.link.send(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
                with contextlib.suppress(BlockingIOError):
                    _, self.peer = self.sock.recvfrom(65536)
                time.sleep(0.01)
        if self.sock is None or (self.kind.startswith("udp") and self.peer is None):
            raise RuntimeError(f"socket run: cannot reach {rcv.name} on {self.url}")
        if self.kind.startswith("tcp"):
            self.sock.setblocking(True)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def send(self, data: bytes) -> None:
        if self.kind.startswith("tcp"):
            self.sock.sendall(data)
        else:
            for i in range(0, len(data), 60000):
                self.sock.sendto(data[i : i + 60000], self.peer)

    def drain(self) -> None:
        if self.kind == "udpout" or self.kind.startswith("tcp"):
            self.sock.setblocking(False)
            with contextlib.suppress(BlockingIOError, OSError):
                for _ in range(1000):
                    if not self.sock.recv(65536):
                        break
            if self.kind.startswith("tcp"):
                self.sock.setblocking(True)

    def close(self) -> None:
        for s in (self.sock, self.server):
            if s is not None:
                s.close()


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_receiver(name: str, frames: int, *, seed: int = 1, socket_run: bool = False,
                 hang_s: float = 2.0, workdir: Path | None = None) -> Report:  # fmt: skip
    """Fuzz one receiver with ``frames`` frames (in-process, or over a real socket)."""
    import logging

    logging.disable(logging.CRITICAL)  # millions of refusals are expected, not news
    cls = RECEIVERS[name]
    rng = random.Random(f"{seed}:{name}:{socket_run}")
    workdir = workdir or Path(tempfile.mkdtemp(prefix="hil-fuzz-"))
    report = Report(name, "socket" if socket_run else "in-process")
    feeder = _SocketFeeder(cls) if socket_run else None
    rcv = cls(feeder.url if feeder else "udpin:127.0.0.1:0", workdir)
    gen = FrameGenerator(rng, cls.valid, cls.src, cls.signing_key)
    if cls.signing_key is not None:
        rcv.link.mav.signing.timestamp = SIGNING_EPOCH  # the generator's clock (see there)
    rcv.gen = gen
    if feeder:
        feeder.connect(rcv)
        rcv._socket_slack = 0
    old = signal.signal(signal.SIGALRM, _on_alarm)
    old_prof = signal.signal(signal.SIGPROF, _on_alarm)
    wall_s = max(10.0, 5.0 * hang_s)
    t0 = time.perf_counter()
    try:
        while report.frames < frames:
            cat, data, n = gen.next()
            report.frames += n
            report.chunks += 1
            report.by_category[cat] = report.by_category.get(cat, 0) + n
            start = time.perf_counter()
            try:
                # CPU time finds a spinning loop whatever the machine's load; a generous wall
                # clock finds a frame that blocks
                signal.setitimer(signal.ITIMER_PROF, hang_s)
                signal.setitimer(signal.ITIMER_REAL, wall_s)
                if feeder is None:
                    rcv.feed(data, time.monotonic())
                else:
                    _pump_socket(feeder, rcv, data)
                _disarm_timers()
            except FrameTimeout:
                _disarm_timers()
                report.hangs += 1
                report.examples.append(f"hang on {cat} frame {data[:40].hex()}")
            except Exception as exc:  # noqa: BLE001 - a crash is what we count
                _disarm_timers()
                report.crashes += 1
                tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
                where = traceback.extract_tb(exc.__traceback__)[-3:]
                at = " <- ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}"
                                 for f in reversed(where))  # fmt: skip
                report.examples.append(f"crash on {cat} frame {data[:40].hex()}: {tb} at {at}")
            report.max_frame_ms = max(report.max_frame_ms, (time.perf_counter() - start) * 1e3)
            problem = rcv.check()
            if problem is not None:
                report.violations += 1
                report.examples.append(f"after {cat}: {problem}")
                if report.violations > 50:
                    break
    finally:
        _disarm_timers()
        signal.signal(signal.SIGALRM, old)
        signal.signal(signal.SIGPROF, old_prof)
        report.elapsed_s = time.perf_counter() - t0
        counters = rcv.link.counters()
        report.accepted = counters["rx_frames"]
        report.rejected = _drop_counts(counters)
        report.garbage_bytes = counters["garbage_bytes"]
        report.state_finite = rcv.state_finite()
        rcv.close()
        report.extra = rcv.extra()
        if isinstance(rcv, Station):
            problem = rcv.check_tlog()
            if problem:
                report.violations += 1
                report.examples.append(problem)
        if feeder:
            feeder.close()
        logging.disable(logging.NOTSET)
    return report


def _pump_socket(feeder: _SocketFeeder, rcv: Receiver, data: bytes) -> None:
    before = rcv.link.counters()["rx_bytes"]
    feeder.send(data)
    deadline = time.monotonic() + 1.0
    while rcv.link.counters()["rx_bytes"] < before + len(data) and time.monotonic() < deadline:
        rcv.pump(time.monotonic())
    feeder.drain()


def _run_one(args: tuple) -> list[Report]:
    name, frames, socket_frames, seed, hang_s = args
    reports = [run_receiver(name, frames, seed=seed, hang_s=hang_s)]
    if socket_frames:
        reports.append(run_receiver(name, socket_frames, seed=seed, socket_run=True,
                                    hang_s=hang_s))  # fmt: skip
    return reports


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m harness.fuzz``; exit status 1 on any crash, hang or violation."""
    ap = argparse.ArgumentParser(prog="python -m harness.fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000, help="frames per receiver in-process")
    ap.add_argument("--socket-frames", type=int, default=None,
                    help="frames per receiver over a real socket (default frames/50, at most "
                         "20000)")  # fmt: skip
    ap.add_argument("--receiver", action="append", choices=list(RECEIVERS),
                    help="fuzz only these (repeatable; default all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hang-s", type=float, default=2.0,
                    help="time box of one frame: CPU s (wall clock: 5 x, at least 10 s)")
    ap.add_argument("--jobs", type=int, default=min(len(RECEIVERS), os.cpu_count() or 1))
    a = ap.parse_args(argv)
    socket_frames = a.socket_frames
    if socket_frames is None:
        socket_frames = min(20_000, a.frames // 50)
    names = a.receiver or list(RECEIVERS)
    _law()  # design the gains once, before the workers need them
    jobs = [(n, a.frames // RECEIVERS[n].share, socket_frames // RECEIVERS[n].share, a.seed,
             a.hang_s) for n in names]  # fmt: skip
    t0 = time.perf_counter()
    if a.jobs > 1 and len(jobs) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(a.jobs) as pool:
            results = list(pool.map(_run_one, jobs))
    else:
        results = [_run_one(j) for j in jobs]
    ok = True
    for reports in results:
        for r in reports:
            print("\n".join(r.lines()))
            ok = ok and r.ok
    total = sum(r.frames for rs in results for r in rs)
    print(f"fuzz: {total} frames, {len(names)} receivers, {time.perf_counter() - t0:.0f} s: "
          f"{'PASS' if ok else 'FAIL'}")  # fmt: skip
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
