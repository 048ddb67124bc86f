"""MAVLink telemetry logs (``.tlog``): writing, reading, and time series for analysis.

A ``.tlog`` is the format of QGroundControl, MAVProxy and Mission Planner, read by pymavlink's
``mavutil.mavlink_connection(path)``, ``mavlogdump.py`` and MAVExplorer: a sequence of records,
each an 8-byte big-endian unsigned timestamp (microseconds since the Unix epoch) followed by one
raw MAVLink frame exactly as received (v1 ``0xFE`` or v2 ``0xFD``, signature included).

:class:`TlogWriter` survives a crash: it hands its buffer to the OS at least every
``flush_interval`` s and fsyncs at least every ``fsync_interval`` s, both checked on every write
and on :meth:`TlogWriter.poll` (which the monitor calls whenever its receive loop wakes), so a
station killed with SIGKILL loses at most the last ``flush_interval`` s of messages, and a power
cut at most the last ``fsync_interval`` s. :func:`iter_records` tolerates a truncated final
record.
"""

from __future__ import annotations

import math
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from plant import signals  # noqa: E402
from plant.signals import Channel  # noqa: E402

_TS = struct.Struct(">Q")
MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD

# The actuator channels on SERVO_OUTPUT_RAW (servo ``c.index + 1``, as a PX4 PWM output
# carries them) and HIL_ACTUATOR_CONTROLS (``controls[c.index]``): plant.signals.ACTUATORS.


def channel_from_pwm(c: Channel, pwm_us: float) -> float:
    """Normalized value of channel ``c`` from a pulse width (us), clipped to the channel's
    range (the actuator saturates there); NaN for 0 us (MAVLink's "output not used") or a
    pulse outside 500..2500 us."""
    v = c.value(pwm_us)
    return v if math.isnan(v) else min(c.hi, max(c.lo, v))


def frame_length(header: bytes) -> int | None:
    """Total length in bytes of the MAVLink frame starting ``header`` (needs 3 bytes).

    Returns ``None`` if the first byte is not a MAVLink magic byte.
    """
    if len(header) < 3:
        return None
    magic, payload_len = header[0], header[1]
    if magic == MAGIC_V2:
        signed = header[2] & 0x01  # incompat_flags: MAVLINK_IFLAG_SIGNED
        return 10 + payload_len + 2 + (13 if signed else 0)
    if magic == MAGIC_V1:
        return 6 + payload_len + 2
    return None


class TlogWriter:
    """Append MAVLink frames to a ``.tlog`` file, flushing often enough to survive a crash.

    Parameters
    ----------
    path : str or Path
        File to create (parent folders are made); an existing file is truncated.
    flush_interval : float
        Longest time (s) buffered records stay in the process before going to the OS.
    fsync_interval : float
        Longest time (s) between fsyncs of the file to the disk.

    Examples
    --------
    >>> with TlogWriter("/tmp/x.tlog") as log:      # doctest: +SKIP
    ...     log.write(msg.get_msgbuf())
    """

    def __init__(
        self, path: str | Path, *, flush_interval: float = 0.25, fsync_interval: float = 0.5
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb", buffering=64 * 1024)  # noqa: SIM115
        self.flush_interval = flush_interval
        self.fsync_interval = fsync_interval
        now = time.monotonic()
        self._last_flush = now
        self._last_fsync = now
        self._dirty = False
        self.records = 0

    def write(self, frame: bytes | bytearray, t_us: int | None = None) -> None:
        """Append one raw MAVLink frame, stamped ``t_us`` (us since epoch; default: now)."""
        if t_us is None:
            t_us = time.time_ns() // 1000
        self._f.write(_TS.pack(int(t_us)))
        self._f.write(bytes(frame))
        self.records += 1
        self._dirty = True
        self.poll()

    def poll(self) -> None:
        """Flush and fsync if their intervals have passed; call this regularly when idle."""
        if not self._dirty:
            return
        now = time.monotonic()
        if now - self._last_fsync >= self.fsync_interval:
            self.flush(fsync=True)
        elif now - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self, *, fsync: bool = False) -> None:
        """Hand buffered records to the OS, and to the disk with ``fsync=True``."""
        self._f.flush()
        now = time.monotonic()
        self._last_flush = now
        if fsync:
            os.fsync(self._f.fileno())
            self._last_fsync = now
            self._dirty = False

    def close(self) -> None:
        """Flush, fsync and close the file."""
        if not self._f.closed:
            self.flush(fsync=True)
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class TlogContents:
    """What :func:`iter_records` found besides the records: bytes left after the last one."""

    trailing_bytes: int = 0


def iter_records(
    path: str | Path, contents: TlogContents | None = None
) -> Iterator[tuple[int, bytes]]:
    """Yield ``(t_us, frame)`` for each complete record of a ``.tlog``.

    Stops quietly at a truncated final record (a crash while writing) or at bytes that do not
    start a MAVLink frame; their count goes to ``contents.trailing_bytes`` if given.
    """
    data = Path(path).read_bytes()
    pos = 0
    n = len(data)
    while pos + _TS.size + 3 <= n:
        (t_us,) = _TS.unpack_from(data, pos)
        length = frame_length(data[pos + 8 : pos + 11])
        if length is None or pos + 8 + length > n:
            break
        yield t_us, data[pos + 8 : pos + 8 + length]
        pos += 8 + length
    if contents is not None:
        contents.trailing_bytes = n - pos


def new_parser() -> mavlink2.MAVLink:
    """A MAVLink 2 (common dialect) parser that returns bad frames instead of raising."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav


def decode_frame(parser: mavlink2.MAVLink, frame: bytes) -> list:
    """Decode one raw frame into pymavlink messages (bad CRC gives ``MAVLink_bad_data``)."""
    try:
        msgs = parser.parse_buffer(frame) or []
    except Exception:  # noqa: BLE001 - network or file input: never crash on it
        return []
    return msgs


def read_messages(path: str | Path) -> Iterator[tuple[float, object]]:
    """Yield ``(t_s, msg)`` for each valid message of a ``.tlog``; ``t_s`` is epoch seconds.

    Frames with a bad checksum are skipped.
    """
    parser = new_parser()
    for t_us, frame in iter_records(path):
        for msg in decode_frame(parser, frame):
            if msg.get_type() == "BAD_DATA":
                continue
            yield t_us / 1e6, msg


def quaternion_to_euler_deg(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Roll, pitch, yaw (deg, ZYX) from a MAVLink quaternion ``(w, x, y, z)``."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def actuators_from_message(msg: object) -> tuple[float, ...] | None:
    """Normalized values of the channels of :data:`plant.signals.ACTUATORS`, in its order, from
    SERVO_OUTPUT_RAW (pulse widths, :func:`channel_from_pwm`) or HIL_ACTUATOR_CONTROLS (the
    controls as they are); else ``None``."""
    kind = msg.get_type()
    if kind == "SERVO_OUTPUT_RAW":
        return tuple(channel_from_pwm(c, getattr(msg, f"servo{c.index + 1}_raw"))
                     for c in signals.ACTUATORS)
    if kind == "HIL_ACTUATOR_CONTROLS":
        controls = msg.controls
        return tuple(float(controls[c.index]) for c in signals.ACTUATORS)
    return None


@dataclass
class FlightSeries:
    """Time series of one flight, from a ``.tlog`` (see :func:`load_series`).

    Times are in s. ``t`` is the flight controller's clock (ATTITUDE ``time_boot_ms``; in
    lockstep HIL that is simulation time), or log time since the first record when the FC
    reports no boot time. Angles in degrees; positions in m, NED.
    """

    t: np.ndarray  # (N,) ATTITUDE sample times
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    actuators: np.ndarray  # (N, 4) at t, zero-order hold of the last reading (NaN before)
    actuator_t: np.ndarray  # (M,) times of the actuator readings themselves
    actuator_raw: np.ndarray  # (M, 4)
    position_t: np.ndarray  # (K,)
    position: np.ndarray  # (K, 3) LOCAL_POSITION_NED x, y, z
    altitude_t: np.ndarray  # (J,)
    altitude: np.ndarray  # (J,) GLOBAL_POSITION_INT relative_alt in m
    command_t: np.ndarray  # (L,) ATTITUDE_TARGET times
    command: np.ndarray  # (L, 3) commanded roll, pitch, yaw in deg
    time_base: str = "boot"
    messages: dict[str, int] = field(default_factory=dict)


def _arr(rows: list, width: int | None = None) -> np.ndarray:
    if width is None:
        return np.asarray(rows, dtype=float).reshape(-1)
    return np.asarray(rows, dtype=float).reshape(-1, width)


def _zero_order_hold(t: np.ndarray, t_src: np.ndarray, values: np.ndarray) -> np.ndarray:
    out = np.full((t.shape[0], values.shape[1]), np.nan)
    if t_src.size == 0 or t.size == 0:
        return out
    idx = np.searchsorted(t_src, t, side="right") - 1
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


class SeriesBuilder:
    """Accumulates messages into a :class:`FlightSeries`: the one path used both by the live
    monitor (message by message, as they arrive) and by :func:`load_series` (from a log), so
    that a live summary and a replayed one are computed from the same arrays."""

    def __init__(self) -> None:
        self.att: list = []
        self.act: list = []
        self.pos: list = []
        self.alt: list = []
        self.cmd: list = []
        self.counts: dict[str, int] = {}
        self.t_first: float | None = None

    def add(self, t_log: float, msg) -> None:
        """Take one decoded message received at log time ``t_log`` (s since the epoch)."""
        if self.t_first is None:
            self.t_first = t_log
        rel = t_log - self.t_first
        kind = msg.get_type()
        self.counts[kind] = self.counts.get(kind, 0) + 1
        boot = getattr(msg, "time_boot_ms", None)
        tb = boot / 1000.0 if boot is not None else None
        if kind == "ATTITUDE":
            self.att.append(
                (tb, rel, math.degrees(msg.roll), math.degrees(msg.pitch), math.degrees(msg.yaw))
            )
            return
        u = actuators_from_message(msg)
        if u is not None:
            tb = msg.time_usec / 1e6  # both carry time since FC boot in us
            self.act.append((tb, rel, *u))
        elif kind == "LOCAL_POSITION_NED":
            self.pos.append((tb, rel, msg.x, msg.y, msg.z))
        elif kind == "GLOBAL_POSITION_INT":
            self.alt.append((tb, rel, msg.relative_alt / 1000.0))
        elif kind == "ATTITUDE_TARGET" and not (msg.type_mask & 0x80):
            self.cmd.append((tb, rel, *quaternion_to_euler_deg(tuple(msg.q))))

    def build(self) -> FlightSeries:
        """The arrays of everything added so far."""
        return _build_series(self.att, self.act, self.pos, self.alt, self.cmd, self.counts)


def load_series(path: str | Path) -> FlightSeries:
    """Extract the attitude, actuator and position time series of a ``.tlog`` into arrays."""
    b = SeriesBuilder()
    for t_log, msg in read_messages(path):
        b.add(t_log, msg)
    return b.build()


def _build_series(att, act, pos, alt, cmd, counts) -> FlightSeries:
    use_boot = bool(att) and any(r[0] for r in att)
    base = "boot" if use_boot else "log"

    def times(rows: list) -> np.ndarray:
        if use_boot:
            return _arr([r[0] if r[0] is not None else math.nan for r in rows])
        return _arr([r[1] for r in rows])

    a = _arr([r[2:] for r in att], 3)
    t = times(att)
    act_t = times(act)
    act_v = _arr([r[2:] for r in act], 4)
    order = np.argsort(act_t, kind="stable")
    act_t, act_v = act_t[order], act_v[order]
    return FlightSeries(
        t=t,
        roll=a[:, 0],
        pitch=a[:, 1],
        yaw=a[:, 2],
        actuators=_zero_order_hold(t, act_t, act_v),
        actuator_t=act_t,
        actuator_raw=act_v,
        position_t=times(pos),
        position=_arr([r[2:] for r in pos], 3),
        altitude_t=times(alt),
        altitude=_arr([r[2] for r in alt]),
        command_t=times(cmd),
        command=_arr([r[2:] for r in cmd], 3),
        time_base=base,
        messages=counts,
    )
