"""hil.codec against pymavlink: the same bytes out, the same messages in, the same counters."""

from __future__ import annotations

import math
import random
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import codec_for, decode_frames
from hil.link import Link
from hil.wire import (
    HIL_ACTUATOR_CONTROLS,
    HIL_GPS,
    HIL_SENSOR,
    HIL_STATE_QUATERNION,
    hil_actuator_controls_fields,
    hil_actuator_controls_to_command,
    hil_gps_fields,
    hil_gps_to_gps,
    hil_sensor_fields,
    hil_sensor_to_imu,
    hil_state_fields,
    hil_state_to_truth,
    mavlink2,
)
from plant.signals import ACTUATORS, ActuatorCommand

pytestmark = pytest.mark.timeout(120)

_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1), "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1), "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1), "int64_t": (-(2**63), 2**63 - 1),
    "uint8_t_mavlink_version": (0, 255),
}  # fmt: skip


def _value(rng: random.Random, ftype: str, zero: bool):
    if zero:  # zeros exercise MAVLink 2's cut of trailing zero bytes
        return 0.0 if ftype in ("float", "double") else 0
    if ftype in ("float", "double"):
        v = rng.choice([rng.uniform(-1e3, 1e3), rng.uniform(-1, 1), math.nan, 1e30])
        return struct.unpack("<f", struct.pack("<f", v))[0] if ftype == "float" else v
    lo, hi = _INT_RANGES[ftype]
    return rng.randint(lo, hi)


def random_message(cls, rng: random.Random):
    """An instance of ``cls`` with random fields (some all-zero tails)."""
    args = []
    zero_tail = rng.random() < 0.3
    n = len(cls.fieldnames)
    for i, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        zero = zero_tail and i > n // 2
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if length:
            args.append([_value(rng, ftype, zero) for _ in range(length)])
        else:
            args.append(_value(rng, ftype, zero))
    return cls(*args)


def _same(a, b) -> bool:
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


CODEC_CLASSES = [cls for cls in mavlink2.mavlink_map.values() if "char" not in cls.fieldtypes]


def test_codec_covers_the_simulator_and_telemetry_messages():
    names = {cls.msgname for cls in CODEC_CLASSES}
    for name in ("HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "HIL_ACTUATOR_CONTROLS",
                 "HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT",
                 "LOCAL_POSITION_NED", "SERVO_OUTPUT_RAW", "COMMAND_LONG", "COMMAND_ACK"):
        assert name in names and codec_for(mavlink2.mavlink_map[
            getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")].id) is not None
    assert codec_for(mavlink2.MAVLINK_MSG_ID_STATUSTEXT) is None  # char[]: pymavlink's
    assert codec_for(60_000) is None  # unknown id


@pytest.mark.parametrize("cls", CODEC_CLASSES, ids=lambda c: c.msgname)
def test_encode_equals_pymavlink_pack_and_decode_equals_pymavlink_decode(cls):
    rng = random.Random(cls.id)
    codec = codec_for(cls.id)
    ref = mavlink2.MAVLink(None, srcSystem=7, srcComponent=42)
    reader = mavlink2.MAVLink(None, srcSystem=255, srcComponent=0)
    for k in range(20):
        msg = random_message(cls, rng)
        ref.seq = (k * 37) % 256
        seq = ref.seq
        want = msg.pack(ref)
        got = codec.encode(codec.fields_of(msg), seq, 7, 42)
        assert got == want, f"{cls.msgname}: {got.hex()} != {want.hex()}"
        msgs, taken = decode_frames(got)
        assert taken == len(got) and len(msgs) == 1
        mine, theirs = msgs[0], reader.decode(bytearray(want))
        assert mine.get_type() == theirs.get_type() == cls.msgname
        for name in cls.fieldnames:
            assert _same(getattr(mine, name), getattr(theirs, name)), name
        assert (mine.get_srcSystem(), mine.get_srcComponent(), mine.get_seq()) == (7, 42, seq)
        assert bytes(mine.get_msgbuf()) == want and mine.get_crc() == theirs.get_crc()
        assert sorted(vars(mine)) == sorted(vars(theirs))  # the same attributes, no more
        assert mine.to_dict().keys() == theirs.to_dict().keys()


def test_decode_stops_at_what_it_does_not_take():
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    text = mavlink2.MAVLink_statustext_message(6, b"hello").pack(mav)
    bad = bytearray(hb)
    bad[-1] ^= 0xFF
    for tail in (text, bytes(bad), hb[:-1], b"\x00garbage", b"\xfe\x09" + bytes(15)):
        msgs, taken = decode_frames(hb + hb + tail)
        assert len(msgs) == 2 and taken == 2 * len(hb), tail


def _stream(rng: random.Random) -> list[bytes]:
    """Chunks of a link's byte stream: valid frames of many types, with corrupt, truncated,
    unknown, MAVLink 1 and char[] frames among them, cut at random places."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    pieces = []
    for _ in range(400):
        r = rng.random()
        if r < 0.05:
            pieces.append(mavlink2.MAVLink_statustext_message(4, b"text").pack(mav))
        elif r < 0.08:
            pieces.append(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(
                mav1, force_mavlink1=True))
        else:
            frame = bytearray(random_message(rng.choice(CODEC_CLASSES), rng).pack(mav))
            r = rng.random()
            if r < 0.05:
                frame[rng.randrange(1, len(frame))] ^= 1 << rng.randrange(8)
            elif r < 0.08:
                frame = frame[: rng.randrange(1, len(frame))]
            elif r < 0.1:
                frame[7] = 0xFF  # unknown id
            pieces.append(bytes(frame))
        if rng.random() < 0.02:
            pieces.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 30))))
    data = b"".join(pieces)
    cuts = sorted(rng.sample(range(1, len(data)), 120))
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)], strict=True)]


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("seed", range(6))
def test_link_fast_and_pymavlink_decoding_give_the_same_messages_and_counters(seed):
    """Link.fast_decode is only a faster way to the same result, bad input included."""
    chunks = _stream(random.Random(seed))
    results = []
    for fast in (True, False):
        link = Link(f"udpin:127.0.0.1:{_udp_port()}", name=f"fast={fast}", validator=None)
        link.fast_decode = fast
        out: list = []
        try:
            for chunk in chunks:
                link._feed(chunk, out)
            link._flush_parser_at_eof()
            counts = link.counters()
        finally:
            link.close()
        results.append(([(m.get_type(), bytes(m.get_msgbuf())) for m in out], counts))
    (fast_msgs, fast_counts), (slow_msgs, slow_counts) = results
    assert fast_msgs == slow_msgs
    assert fast_counts == slow_counts
    assert len(fast_msgs) > 250


def test_send_fields_writes_what_send_writes():
    """The hot path (fields, no message object) and send(msg) put the same frame on the wire,
    and share the link's sequence numbers."""
    written: list[bytes] = []

    class Capture(Link):
        def write(self, buf):  # noqa: D102 - capture instead of a transport
            written.append(bytes(buf))

    link = Capture(f"udpin:127.0.0.1:{_udp_port()}", source_system=1, source_component=51)
    try:
        codec = codec_for(mavlink2.MAVLINK_MSG_ID_HIL_SENSOR)
        fields = (5, 0.1, 0.2, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 15.0,
                  7681, 0)  # fmt: skip
        link.send(codec.cls(*fields))
        link.send_fields(codec, fields)
        ref = mavlink2.MAVLink(None, srcSystem=1, srcComponent=51)
        assert written[0] == codec.cls(*fields).pack(ref)
        ref.seq += 1
        assert written[1] == codec.cls(*fields).pack(ref)
        assert link.mav.seq == 2
        assert not link.send_fields(codec, (-1, *fields[1:]))  # time_usec negative: uint64
        assert link.counters()["tx_dropped"] == 1
    finally:
        link.close()


# ---------------------------------------------------------------------------------------------
# The wire's resolution is plant.link_resolution's (what the offline closed loop reproduces)

_SIM_MAV = mavlink2.MAVLink(None, srcSystem=1, srcComponent=51)


def _through_the_wire(codec, fields):
    """The message hil-fc (or hil-plant) decodes from the frame of ``fields``."""
    frame = codec.encode(fields, 0, 1, 51)
    msgs, taken = decode_frames(frame)
    assert taken == len(frame) and len(msgs) == 1
    assert bytes(frame) == codec.cls(*fields).pack(_SIM_MAV)  # pymavlink writes the same
    return msgs[0]


def _times(_unused=None):
    """Times (s): any, multiples of the 4 ms period, and ties of the microsecond rounding."""
    return st.one_of(st.floats(0.0, 1e5), st.integers(0, 10**8).map(lambda k: k * 0.004),
                     st.integers(0, 10**8).map(lambda k: (k + 0.5) * 1e-6))


_finite = {"allow_nan": False, "allow_infinity": False}


@settings(max_examples=300, deadline=None)
@given(t=_times(None), v=st.lists(st.floats(-400.0, 400.0, **_finite), min_size=9, max_size=9),
       p=st.floats(10.0, 1200.0), alt=st.floats(-900.0, 29_000.0), temp=st.floats(-80.0, 140.0))
def test_hil_sensor_on_the_wire_is_link_resolution(t, v, p, alt, temp):
    from plant import link_resolution as lr
    from plant.readings import ImuReading

    imu = ImuReading(t, np.array(v[0:3]), np.array(v[3:6]) / 4.0, np.array(v[6:9]) / 40.0,
                     p, 0.0, alt, temp)
    got = hil_sensor_to_imu(_through_the_wire(HIL_SENSOR, hil_sensor_fields(imu)))
    want = np.array([*imu.accel, *imu.gyro, *imu.mag, p, alt, temp])
    expect = np.empty_like(want)
    lr.f32_into(want, expect)
    compiled = np.empty_like(want)
    lr.nb.f32_into(want, compiled)
    out = np.array([*got.accel, *got.gyro, *got.mag, got.abs_pressure, got.pressure_alt,
                    got.temperature])
    assert out.tolist() == expect.tolist() == compiled.tolist()
    assert got.time_s == lr.wire_time(t) == lr.nb.wire_time(t) == lr.seconds(lr.usec(t))
    assert got.diff_pressure == 0.0


@settings(max_examples=300, deadline=None)
@given(t=_times(None), lat=st.floats(-89.9, 89.9), lon=st.floats(-179.9, 179.9),
       alt=st.floats(-900.0, 40_000.0),
       vel=st.lists(st.floats(-400.0, 400.0, **_finite), min_size=3, max_size=3),
       eph=st.floats(0.0, 800.0), epv=st.floats(0.0, 800.0))
def test_hil_gps_on_the_wire_is_link_resolution(t, lat, lon, alt, vel, eph, epv):
    """Fields rounded half to even, velocities clipped to int16 cm/s, accuracies to uint16
    cm."""
    from plant import link_resolution as lr
    from plant.readings import GpsReading

    fix = GpsReading(t, lat, lon, alt, np.array(vel), eph, epv, 3, 12)
    got = hil_gps_to_gps(_through_the_wire(HIL_GPS, hil_gps_fields(fix)))
    args = (lat, lon, alt, *vel, eph, epv)
    out = (got.lat_deg, got.lon_deg, got.alt_m, *got.vel_ned.tolist(), got.eph_m, got.epv_m)
    assert out == lr.gps_resolution(*args) == lr.nb.gps_resolution(*args)
    assert got.time_s == lr.wire_time(t)
    assert all(-327.68 <= x <= 327.67 for x in got.vel_ned)


@settings(max_examples=200, deadline=None)
@given(t=_times(None), q=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4),
       v=st.lists(st.floats(-400.0, 400.0, **_finite), min_size=9, max_size=9),
       lat=st.floats(-89.9, 89.9), lon=st.floats(-179.9, 179.9), alt=st.floats(-900.0, 40_000.0))
def test_hil_state_quaternion_on_the_wire_is_link_resolution(t, q, v, lat, lon, alt):
    from plant import link_resolution as lr
    from plant.geodesy import Home
    from plant.readings import TruthSample

    quat = np.array(q)
    if np.linalg.norm(quat) < 0.1:
        quat = np.array([1.0, 0.0, 0.0, 0.0])
    quat /= np.linalg.norm(quat)
    truth = TruthSample(t, quat, np.array(v[0:3]) / 5.0, np.zeros(3), np.array(v[3:6]), lat, lon,
                        alt, np.array(v[6:9]), 3.0)
    got = hil_state_to_truth(_through_the_wire(HIL_STATE_QUATERNION, hil_state_fields(truth)),
                             Home(lat, lon, alt))
    args = (truth.quat, truth.rates, lat, lon, alt, truth.vel_ned, truth.accel_body)
    want, compiled = np.empty(16), np.empty(16)
    lr.state_resolution(*args, want)
    lr.nb.state_resolution(*args, compiled)
    out = [*got.quat, *got.rates, got.lat_deg, got.lon_deg, got.alt_m, *got.vel_ned,
           *got.accel_body]
    assert out == want.tolist() == compiled.tolist()
    assert got.time_s == lr.wire_time(t)


@settings(max_examples=300, deadline=None)
@given(t=st.integers(0, 2**63 - 1), armed=st.booleans(), u=st.lists(
    st.floats(-1.0, 1.0), min_size=len(ACTUATORS), max_size=len(ACTUATORS)))
def test_hil_actuator_controls_on_the_wire_is_link_resolution(t, armed, u):
    from plant import link_resolution as lr

    u = [min(c.hi, max(c.lo, x)) for c, x in zip(ACTUATORS, u, strict=True)]
    cmd = ActuatorCommand(*u, armed, t)
    got = hil_actuator_controls_to_command(_through_the_wire(
        HIL_ACTUATOR_CONTROLS, hil_actuator_controls_fields(cmd)))
    want, compiled = np.empty(len(u)), np.empty(len(u))
    lr.command_resolution_into(np.array(u), want)
    lr.nb.command_resolution_into(np.array(u), compiled)
    assert list(got.values()) == want.tolist() == compiled.tolist()
    assert (got.armed, got.time_usec) == (armed, t)


@settings(max_examples=300, deadline=None)
@given(lat0=st.floats(-89.0, 89.0), lon0=st.floats(-179.0, 179.0), alt0=st.floats(-500, 5000),
       d=st.lists(st.floats(-0.05, 0.05), min_size=2, max_size=2), dh=st.floats(-500.0, 500.0))
def test_geodetic_to_ned_is_pymap3d(lat0, lon0, alt0, d, dh):
    """The flight controller's fix -> NED (compiled, and in Python) against pymap3d, within
    about 5 km of the origin: 1e-8 m."""
    import pymap3d

    from plant import link_resolution as lr

    point = (lat0 + d[0], lon0 + d[1], alt0 + dh)
    ref = pymap3d.geodetic2ned(*point, lat0, lon0, alt0)
    for f in (lr.geodetic_to_ned, lr.nb.geodetic_to_ned):
        assert np.allclose(f(*point, lat0, lon0, alt0), ref, rtol=0.0, atol=1e-8)


def _with_a_fifth_channel(monkeypatch):
    """plant.signals.ACTUATORS with one more row (a flap, 900..2100 us), as a fifth channel is
    added: the table is all that changes."""
    from plant import signals

    flap = signals.Channel("flap", len(signals.ACTUATORS), -0.5, 1.0, 0.0, 900, 2100,
                           "a fifth channel: flap, fraction of full deflection")
    table = (*signals.ACTUATORS, flap)
    monkeypatch.setattr(signals, "ACTUATORS", table)
    monkeypatch.setattr(signals, "N_ACTUATORS", len(table))
    monkeypatch.setattr(signals, "ACTUATOR_NAMES", tuple(c.name for c in table))
    return table


class _Command:
    """A command of any number of channels (ActuatorCommand names its four)."""

    def __init__(self, values, armed=True):
        self._values, self.armed = tuple(values), armed

    def values(self):
        return self._values


@pytest.mark.parametrize("extra_row", [False, True], ids=["table", "table+flap"])
def test_every_channel_of_the_table_round_trips_servo_output_raw(monkeypatch, extra_row):
    """hil-fc's SERVO_OUTPUT_RAW (telemetry) -> the station's decoding (tlog), channel by
    channel of plant.signals.ACTUATORS, whatever its length; the station's help names them."""
    from ground_station.cli import _channel_help
    from ground_station.tlog import actuators_from_message
    from hil.autopilot.telemetry import servo_output_raw
    from plant import signals

    table = _with_a_fifth_channel(monkeypatch) if extra_row else signals.ACTUATORS
    rng = random.Random(len(table))
    codec = codec_for(mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
    for _ in range(200):
        values = [rng.uniform(c.lo, c.hi) for c in table]
        msg = servo_output_raw(123_456, _Command(values))
        got = actuators_from_message(_through_the_wire(codec, codec.fields_of(msg)))
        assert len(got) == len(table)
        for c, v, g in zip(table, values, got, strict=True):
            resolution = (c.hi - c.lo) / (c.pwm_hi - c.pwm_lo)  # 1 us of pulse
            assert abs(g - v) <= 0.5 * resolution + 1e-12, c.name
            assert getattr(msg, f"servo{c.index + 1}_raw") == c.pwm(v)
    off = actuators_from_message(servo_output_raw(0, _Command([0.0] * len(table), armed=False)))
    assert len(off) == len(table) and all(math.isnan(v) for v in off)  # disarmed: no pulse
    help_text = _channel_help()
    for c in table:
        assert f"servo{c.index + 1} {c.name} ({c.pwm_lo}-{c.pwm_hi} us" in help_text
