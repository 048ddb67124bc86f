"""Reference runs of the state estimator (controller/estimator.py) through its public API.

`generate` drives `Estimator` (and the flight computer's estimator, controller/flight_computer.py,
hil-fc's) through long deterministic runs:
at rest on the ground, a flight with motion, a GNSS jump rejected then reset, a barometer step
rejected then accepted, non-finite and malformed readings of every kind, time stamps going
backwards, a magnetometer disturbance, IMU gaps longer than ``max_dt``, TRIAD alignment at
several attitudes and a fused GNSS delay of zero. It records every output: the estimate fields
and `healthy` at every IMU sample (and whether the previous estimate came back), every
`update_gps` result, and every ``EVERY`` samples the biases and standard deviations, `health()`
(also at given times), `rejected` and the reset counters. Dictionaries and scalars are kept with
their kind (``bool``, ``int``, ``float``: a numpy scalar counts as its Python kind, since the
pure-Python estimator passed a numpy float input on into some health values; but ``bool`` is not
``int``), floats exactly (``repr``).

tests/test_estimator.py runs `generate` against the current code and requires exact equality
with tests/data/estimator_reference.npz, written by the pure-Python estimator before it became
a compiled kernel. Write it again (``python -m tests.estimator_reference``) only when the
estimator's results are meant to change. The inputs come from the plant and sensor models
(numpy's seeded generators, the compiled plant) and the estimator calls libm (sin, cos, atan2,
pow): the file holds the last bits of the development machine's glibc, which another libm
may not reproduce.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
from pathlib import Path
from typing import Any

import numpy as np

from controller.estimator import Estimator, EstimatorConfig
from controller.flight_computer import FlightComputer
from plant.frames import dcm, euler_to_quat
from plant.geodesy import Home, geodetic_to_ned
from plant.params import load_params
from plant.readings import GpsReading
from plant.sensors import SensorConfig, SensorSuite
from plant.sim import Simulator
from plant.trim import resting_state, trim

PATH = Path(__file__).resolve().parent / "data" / "estimator_reference.npz"
G = 9.80665
IMU_DT = 0.004  # s, 250 Hz
EVERY = 25  # samples between snapshots of the slower outputs (10 Hz)
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
ZERO = np.zeros(3)


def canon(v: Any) -> Any:
    """A JSON-able form of an output that keeps its type: ``[type name, value]``; dicts as
    lists of ``[key, canon(value)]`` in their order; NaN as the string ``"nan"``."""
    if isinstance(v, dict):
        return [[k, canon(x)] for k, x in v.items()]
    if isinstance(v, bool | np.bool_):
        name = "bool"
    elif isinstance(v, int | np.integer):
        name = "int"
    elif isinstance(v, float | np.floating):  # numpy scalars as their Python kind
        name = "float"
    else:
        name = type(v).__name__
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float):
        return [name, "nan" if v != v else v]
    if isinstance(v, bool | int | str) or v is None:
        return [name, v]
    if isinstance(v, np.ndarray):
        return [name, str(v.dtype), list(v.shape), canon_list(v.tolist())]
    return [name, repr(v)]


def canon_list(values: list) -> list:
    return [canon_list(x) if isinstance(x, list) else canon(x) for x in values]


class Run:
    """The record of one run."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.rows: list[tuple[float, ...]] = []
        self.flags: list[tuple[bool, bool]] = []
        self.props: list[np.ndarray] = []
        self.gps: list[bool] = []
        self.log: list[list] = []
        self._last: Any = None

    def imu(self, est: Estimator, reading: Any) -> Any:
        e = est.update_imu(reading)
        self.rows.append((e.t, *e.pos_ned.tolist(), *e.vel_ned.tolist(), *e.quat.tolist(),
                          *e.rates.tolist()))
        healthy = est.healthy
        self.flags.append((e is self._last, bool(healthy)))
        if len(self.rows) == 1 or e is not est.estimate:
            self.log.append(["estimate", len(self.rows), canon(type(e).__name__),
                             canon(e is est.estimate),
                             [canon(getattr(e, f)) if f == "t" else
                              [type(getattr(e, f)).__name__, str(getattr(e, f).dtype),
                               list(getattr(e, f).shape)]
                              for f in ("t", "pos_ned", "vel_ned", "quat", "rates")]])
        self._last = e
        if len(self.rows) % EVERY == 0:
            self.snapshot(est)
        return e

    def fix(self, est: Estimator, reading: Any) -> bool:
        ok = est.update_gps(reading)
        self.gps.append(bool(ok))
        self.log.append(["gps", len(self.rows), canon(ok)])
        return ok

    def snapshot(self, est: Estimator, *now: float) -> None:
        self.props.append(np.concatenate((est.gyro_bias, est.accel_bias_ned, est.position_std,
                                          est.velocity_std)))
        self.log.append(["snapshot", len(self.rows), canon(est.health()), canon(est.healthy),
                         canon(est.rejected), canon(est.gps_resets), canon(est.baro_resets),
                         [type(getattr(est, f)).__name__ for f in
                          ("gyro_bias", "accel_bias_ned", "position_std", "velocity_std")]])
        for t in now:
            self.log.append(["health_at", canon(t), canon(est.health(now_s=t))])

    def arrays(self) -> dict[str, np.ndarray]:
        n = self.name
        return {f"{n}.est": np.array(self.rows, dtype=float).reshape(-1, 14),
                f"{n}.flags": np.array(self.flags, dtype=bool).reshape(-1, 2),
                f"{n}.props": np.array(self.props, dtype=float).reshape(-1, 12),
                f"{n}.gps": np.array(self.gps, dtype=bool)}


# ----------------------------------------------------------------------------- runs


def _static(run: Run, est: Estimator, sensors: SensorSuite, t0: float, seconds: float,
            quat: np.ndarray = LEVEL, pos0=ZERO, vel=ZERO, gps: bool = True,
            gps_pos=None, edit=None) -> float:
    """Constant attitude and velocity as truth; returns the time of the next sample.
    ``gps_pos`` (a position) replaces the receiver's truth; ``edit`` changes each reading."""
    force = dcm(quat).T @ np.array([0.0, 0.0, -G])
    vel = np.asarray(vel, dtype=float)
    n = int(round(seconds / IMU_DT))
    for k in range(n):
        t = t0 + k * IMU_DT
        pos = np.asarray(pos0, dtype=float) + vel * t
        r = sensors.imu(t, quat, ZERO, force, pos, vel)
        fix = sensors.gps(t, pos if gps_pos is None else np.asarray(gps_pos, dtype=float), vel)
        run.imu(est, r if edit is None else edit(r))
        if gps and fix is not None:
            run.fix(est, fix)
    return t0 + n * IMU_DT


def flown(sim: Simulator, sensors: SensorSuite, seconds: float, u_of_t):
    """The plant flown open loop on ``u_of_t(t)`` for ``seconds``, one IMU sample at a time:
    yields ``(t, x, vel_ned, imu, fix)`` (``fix`` None when no GNSS sample is due), and steps
    the plant (4 x 1 ms) when the caller asks for the next one."""
    for k in range(int(round(seconds / IMU_DT))):
        t = k * IMU_DT
        x = sim.x
        vel = dcm(x[6:10]) @ x[3:6]
        imu = sensors.imu(t, x[6:10], x[10:13], sim.specific_force(), x[0:3], vel)
        yield t, x, vel, imu, sensors.gps(t, x[0:3], vel)
        sim.step(u_of_t(t), 4)


def _fly(run: Run, sim: Simulator, sensors: SensorSuite, est: Estimator, seconds: float,
         u_of_t) -> None:
    """`flown`, its sensors fed to ``est`` and recorded."""
    for _, _, _, imu, fix in flown(sim, sensors, seconds, u_of_t):
        run.imu(est, imu)
        if fix is not None:
            run.fix(est, fix)


def _rest(home: Home, params) -> Run:
    """Sitting on the ground (the plant on its feet), heading 30 deg."""
    run = Run("rest")
    sim = Simulator(params, resting_state(params, yaw=math.radians(30.0)))
    est = Estimator(home, baro_zero_m=home.alt_m)
    _fly(run, sim, SensorSuite(SensorConfig(), home, seed=11), est, 3.0, lambda t: np.zeros(4))
    t = est.estimate.t
    run.snapshot(est, t + 0.01, t + 0.3, t + 1.0, math.nan, math.inf, -math.inf)
    return run


def _flight(home: Home, params) -> Run:
    """Open-loop hover trim at 10 m, then vane sines: the vehicle rocks, yaws and drifts."""
    run = Run("flight")
    tr = trim(params, altitude=10.0)
    t_excite = 2.5

    def u_of_t(t: float) -> np.ndarray:
        u = tr.u.copy()
        if t >= t_excite:
            s = t - t_excite
            u[1] += 0.06 * math.sin(2 * math.pi * 0.5 * s)
            u[2] += 0.06 * math.sin(2 * math.pi * 0.3 * s + 1.0)
            u[3] += 0.06 * math.sin(2 * math.pi * 0.2 * s)
        return u

    est = Estimator(home, baro_zero_m=home.alt_m)
    _fly(run, Simulator(params, tr.x), SensorSuite(SensorConfig(), home, seed=4), est, 4.5,
         u_of_t)
    run.snapshot(est)
    return run


def _bad_imu(good: Any, t: float, t_prev: float) -> list[tuple[str, Any]]:
    """Readings with bad (or oddly typed but usable) fields, every kind, built on `good`."""
    rep = dataclasses.replace
    g, a, m = good.gyro, good.accel, good.mag
    return [
        ("gyro nan", rep(good, time_s=t, gyro=np.array([0.0, np.nan, 0.0]))),
        ("gyro inf", rep(good, time_s=t, gyro=np.array([0.0, 0.0, -np.inf]))),
        ("gyro short", rep(good, time_s=t, gyro=np.zeros(2))),
        ("gyro long", rep(good, time_s=t, gyro=np.zeros(4))),
        ("gyro 2-D", rep(good, time_s=t, gyro=g.reshape(3, 1))),
        ("gyro None", rep(good, time_s=t, gyro=None)),
        ("gyro string", rep(good, time_s=t, gyro="abc")),
        ("gyro list", rep(good, time_s=t, gyro=g.tolist())),
        ("gyro tuple of strings", rep(good, time_s=t, gyro=tuple(str(v) for v in g))),
        ("gyro list with None", rep(good, time_s=t, gyro=[0.0, None, 0.0])),
        ("gyro int", rep(good, time_s=t, gyro=np.zeros(3, dtype=np.int64))),
        ("gyro bool", rep(good, time_s=t, gyro=np.zeros(3, dtype=bool))),
        ("gyro float32", rep(good, time_s=t, gyro=g.astype(np.float32))),
        ("gyro range", rep(good, time_s=t, gyro=np.array([40.0, 0.0, 0.0]))),
        ("gyro range -", rep(good, time_s=t, gyro=np.array([0.0, 0.0, -35.5]))),
        ("accel nan", rep(good, time_s=t, accel=np.array([np.nan, 0.0, -G]))),
        ("accel inf", rep(good, time_s=t, accel=np.array([np.inf, 0.0, -G]))),
        ("accel short", rep(good, time_s=t, accel=np.zeros(2))),
        ("accel None", rep(good, time_s=t, accel=None)),
        ("accel range", rep(good, time_s=t, accel=np.array([0.0, 0.0, -200.0]))),
        ("accel int", rep(good, time_s=t, accel=np.array([0, 0, -10]))),
        ("accel list", rep(good, time_s=t, accel=a.tolist())),
        ("accel free fall", rep(good, time_s=t, accel=np.zeros(3))),
        ("accel 2 g", rep(good, time_s=t, accel=2.0 * a)),
        ("mag nan", rep(good, time_s=t, mag=np.array([np.nan, 0.2, 0.4]))),
        ("mag None", rep(good, time_s=t, mag=None)),
        ("mag short", rep(good, time_s=t, mag=np.zeros(2))),
        ("mag zero", rep(good, time_s=t, mag=np.zeros(3))),
        ("mag x3", rep(good, time_s=t, mag=3.0 * m)),
        ("mag list", rep(good, time_s=t, mag=m.tolist())),
        ("mag float32", rep(good, time_s=t, mag=m.astype(np.float32))),
        ("baro nan", rep(good, time_s=t, pressure_alt=math.nan)),
        ("baro inf", rep(good, time_s=t, pressure_alt=-math.inf)),
        ("baro None", rep(good, time_s=t, pressure_alt=None)),
        ("baro string", rep(good, time_s=t, pressure_alt="abc")),
        ("baro numeric string", rep(good, time_s=t, pressure_alt=str(good.pressure_alt))),
        ("baro float64", rep(good, time_s=t, pressure_alt=np.float64(good.pressure_alt))),
        ("baro int", rep(good, time_s=t, pressure_alt=int(round(good.pressure_alt)))),
        ("baro step", rep(good, time_s=t, pressure_alt=good.pressure_alt + 30.0)),
        ("mag nan, baro inf", rep(good, time_s=t, mag=np.array([0.2, np.nan, 0.4]),
                                  pressure_alt=math.inf)),
        ("gyro nan, mag nan", rep(good, time_s=t, gyro=np.array([np.nan] * 3),
                                  mag=np.array([np.nan] * 3))),
        ("accel range, mag zero", rep(good, time_s=t, accel=np.array([170.0, 0.0, 0.0]),
                                      mag=np.zeros(3))),
        ("time nan", rep(good, time_s=math.nan)),
        ("time inf", rep(good, time_s=math.inf)),
        ("time -inf", rep(good, time_s=-math.inf)),
        ("time None", rep(good, time_s=None)),
        ("time string", rep(good, time_s="x")),
        ("time equal", rep(good, time_s=t_prev)),
        ("time back", rep(good, time_s=t_prev - 0.5)),
        ("time float64", rep(good, time_s=np.float64(t))),
        ("no gyro attribute", types.SimpleNamespace(time_s=t, accel=a, mag=m,
                                                    pressure_alt=good.pressure_alt)),
        ("no mag/baro attributes", types.SimpleNamespace(time_s=t, gyro=g, accel=a)),
        ("nothing", object()),
    ]


def _bad_gps(good: GpsReading, t: float) -> list[tuple[str, Any]]:
    """Fixes with bad fields, every kind, stamped `t`, built on `good`."""
    rep = dataclasses.replace
    return [
        ("lat nan", rep(good, time_s=t, lat_deg=math.nan)),
        ("lon inf", rep(good, time_s=t, lon_deg=math.inf)),
        ("alt nan", rep(good, time_s=t, alt_m=math.nan)),
        ("alt None", rep(good, time_s=t, alt_m=None)),
        ("vel nan", rep(good, time_s=t, vel_ned=np.array([0.0, np.nan, 0.0]))),
        ("vel short", rep(good, time_s=t, vel_ned=np.zeros(2))),
        ("vel None", rep(good, time_s=t, vel_ned=None)),
        ("eph nan", rep(good, time_s=t, eph_m=math.nan)),
        ("epv inf", rep(good, time_s=t, epv_m=math.inf)),
        ("time nan", rep(good, time_s=math.nan)),
        ("time string", rep(good, time_s="x")),
        ("time equal", rep(good, time_s=good.time_s)),
        ("time back", rep(good, time_s=good.time_s - 1.0)),
        ("fix 2", rep(good, time_s=t, fix_type=2)),
        ("fix None", rep(good, time_s=t, fix_type=None)),
        ("fix string", rep(good, time_s=t, fix_type="x")),
        ("satellites string", rep(good, time_s=t, satellites_visible="x")),
        ("satellites 3", rep(good, time_s=t, satellites_visible=3)),
        ("eph 6", rep(good, time_s=t, eph_m=6.0)),
        ("epv 11", rep(good, time_s=t, epv_m=11.0)),
        ("lat 95", rep(good, time_s=t, lat_deg=95.0)),
        ("lon 400", rep(good, time_s=t, lon_deg=400.0)),
    ]


def _events(home: Home) -> Run:
    """One estimator through every event, in turn, with short reset times."""
    run = Run("events")
    cfg = EstimatorConfig(gps_reset_s=0.5, baro_reset_s=0.3, gps_delay_s=0.08)
    sensors = SensorSuite(SensorConfig(), home, seed=9)
    est = Estimator(home, cfg, home.alt_m)
    rep = dataclasses.replace
    t = _static(run, est, sensors, 0.0, 2.2)
    run.snapshot(est, t, t + 0.2)
    t = _static(run, est, sensors, t, 0.7, gps_pos=(50.0, 0.0, 0.0))  # receiver jumps 50 m
    t = _static(run, est, sensors, t, 0.2)  # and back: rejected again, then reset again
    t = _static(run, est, sensors, t, 0.5)
    t = _static(run, est, sensors, t, 0.5,
                edit=lambda r: rep(r, pressure_alt=r.pressure_alt + 20.0))  # baro step
    t = _static(run, est, sensors, t, 0.1)
    # non-finite and malformed readings, each between good samples
    force = np.array([0.0, 0.0, -G])
    n_bad = len(_bad_imu(sensors.imu(t, LEVEL, ZERO, force, ZERO, ZERO), t, t))
    for i in range(n_bad):
        good = sensors.imu(t, LEVEL, ZERO, force, ZERO, ZERO)
        run.imu(est, _bad_imu(good, t, est.estimate.t)[i][1])
        t = _static(run, est, sensors, t + IMU_DT, 2 * IMU_DT)
    run.snapshot(est)
    # bad fixes, each followed by three good samples (and a good fix after every fifth)
    fixes = []
    while len(fixes) < 2:
        r = sensors.imu(t, LEVEL, ZERO, force, ZERO, ZERO)
        run.imu(est, r)
        fix = sensors.gps(t, ZERO, ZERO)
        if fix is not None:
            fixes.append(fix)
            run.fix(est, fix)
        t += IMU_DT
    n_bad = len(_bad_gps(fixes[-1], t))
    for k in range(n_bad):
        run.fix(est, _bad_gps(fixes[-1], t - IMU_DT + 1e-4)[k][1])
        t = _static(run, est, sensors, t, 3 * IMU_DT, gps=k % 5 == 4)
    run.snapshot(est)
    good = fixes[-1]
    for fix in (
        rep(good, time_s=t + 1e-4, vel_ned=[0.0, 0.0, 0.0]),  # velocity as a list
        rep(good, time_s=t + 2e-4, fix_type="3"),  # numeric string
        rep(good, time_s=t + 3e-4, vel_ned=np.array([3.0, 0.0, 0.0])),  # velocity glitch
        rep(good, time_s=t + 4e-4, lat_deg=good.lat_deg + 1e-3,  # position and velocity
            vel_ned=np.array([0.0, -3.0, 1.0])),
        rep(good, time_s=t + 5e-4, lat_deg=good.lat_deg + 0.05),  # 5.5 km away
    ):
        run.fix(est, fix)
    t = _static(run, est, sensors, t + 0.004, 0.2)
    # IMU gaps longer than max_dt: 0.2 s, then 1 s (sensors time out meanwhile)
    for gap in (0.2, 1.0):
        run.snapshot(est, t + gap / 2.0)
        t = _static(run, est, sensors, t + gap, 0.12)
    t = _static(run, est, sensors, t, 0.2, edit=lambda r: rep(r, mag=r.mag * 3.0))  # magnet

    def rotated(deg: float):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return lambda r: rep(r, mag=rz @ r.mag)

    t = _static(run, est, sensors, t, 0.2, edit=rotated(8.0))  # heading off, above 5 deg
    t = _static(run, est, sensors, t, 0.2, edit=rotated(178.0))  # about +-180 deg: wraps
    t = _static(run, est, sensors, t, 0.2, edit=rotated(-179.0))
    t = _static(run, est, sensors, t, 0.1)
    # time going backwards by 0.5 s: rejected until it passes the last accepted sample
    t_last = est.estimate.t
    for k in range(10):
        r = sensors.imu(t + k * IMU_DT, LEVEL, ZERO, force, ZERO, ZERO)
        run.imu(est, rep(r, time_s=t_last - 0.5 + k * IMU_DT))
    t = _static(run, est, sensors, t + 10 * IMU_DT, 0.3)
    run.snapshot(est, t, t + 0.06, t + 0.6)
    return run


def _align(home: Home) -> Run:
    """TRIAD alignment at several attitudes (every branch of the quaternion extraction),
    with and without a usable magnetometer, after free fall and after `reset`."""
    run = Run("align")
    sensors = SensorSuite(SensorConfig(), home, seed=21)
    rep = dataclasses.replace
    t = 0.0
    cases = [
        ((0.0, 0.0, 0.0), None), ((0.0, 0.0, 180.0), None), ((180.0, 0.0, 0.0), None),
        ((0.0, 180.0, 0.0), None), ((0.0, 90.0, 0.0), None), ((25.0, -10.0, -120.0), None),
        ((0.0, 0.0, 45.0), "mag nan"), ((0.0, 89.0, 0.0), "mag nan"),
        ((10.0, 5.0, 60.0), "mag x3"), ((0.0, 0.0, 90.0), "free fall"),
    ]
    est = Estimator(home, baro_zero_m=home.alt_m)
    for k, (euler, first) in enumerate(cases):
        if k % 2:
            est.reset()
        else:
            est = Estimator(home, EstimatorConfig(gps_delay_s=0.1 + 0.01 * k), home.alt_m)
        if k == 3:  # a fix before any IMU sample
            fix = GpsReading(t, home.lat_deg, home.lon_deg, home.alt_m, np.zeros(3), 0.5, 0.8,
                             3, 10)
            run.fix(est, fix)
        q = euler_to_quat(*np.radians(euler))
        force = dcm(q).T @ np.array([0.0, 0.0, -G])
        if first is not None:
            for _ in range(3):
                r = sensors.imu(t, q, ZERO, force, ZERO, ZERO)
                if first == "mag nan":
                    r = rep(r, mag=np.array([np.nan, 0.0, 0.0]))
                elif first == "mag x3":
                    r = rep(r, mag=3.0 * r.mag)
                else:
                    r = rep(r, accel=0.1 * r.accel)
                run.imu(est, r)
                t += IMU_DT
        t = _static(run, est, sensors, t, 0.12, quat=q, gps=k % 3 == 0)
        run.snapshot(est)
    return run


def _fc(home: Home) -> Run:
    """The flight computer's estimator (hil-fc's; written against its adapter of then,
    FlightControllerEstimator): nothing before the first 3D fix, its home there. A fix is fused
    at the next step, before its IMU sample (as hil-fc applies HIL_GPS first): the same state
    as when it was fused right after this step's sample."""
    run = Run("fc")
    sensors = SensorSuite(SensorConfig(), home, seed=31)
    fc = FlightComputer(None)
    force = np.array([0.0, 0.0, -G])
    rep = dataclasses.replace
    origin: list[Home] = []

    def step(t: float, fix_type: int = 3) -> None:
        r = sensors.imu(t, LEVEL, ZERO, force, ZERO, ZERO)
        fc.step(r, None)
        fix = sensors.gps(t, ZERO, ZERO)
        if fix is not None:
            if fix_type >= 3 and not origin:
                origin.append(Home(fix.lat_deg, fix.lon_deg, fix.alt_m))
            pos = geodetic_to_ned(origin[0], fix.lat_deg, fix.lon_deg, fix.alt_m) if origin \
                else None
            fc.update_gps(rep(fix, fix_type=fix_type), pos)
        e = fc.estimate()
        run.rows.append((math.nan,) * 14 if e is None else
                        (e.t, *e.pos_ned.tolist(), *e.vel_ned.tolist(), *e.quat.tolist(),
                         *e.rates.tolist()))
        run.flags.append((e is None, bool(fc.healthy())))
        if len(run.rows) % EVERY == 0:
            run.log.append(["fc", len(run.rows), canon(fc.healthy()), canon(e is None)])

    t = 0.0
    for k in range(int(round(1.6 / IMU_DT))):
        step(t, fix_type=1 if k < 50 else 3)
        if k == 250:
            fc.reset_all()
            origin.clear()
        t += IMU_DT
    return run


def _zero_delay(home: Home) -> Run:
    """No GNSS delay (the fix matches a history sample exactly), moving at 5 m/s, tilted."""
    run = Run("zero_delay")
    sensors = SensorSuite(SensorConfig(), home, seed=8)
    est = Estimator(home, EstimatorConfig(gps_delay_s=0.0), home.alt_m)
    q = euler_to_quat(math.radians(3.0), math.radians(-4.0), math.radians(200.0))
    _static(run, est, sensors, 0.0, 1.6, quat=q, vel=(4.0, 3.0, 0.5))
    return run


def generate() -> dict[str, np.ndarray]:
    """Every run's record: arrays per run (``<run>.est`` (n, 14): t, pos, vel, quat, rates;
    ``<run>.flags`` (n, 2): same estimate as before, healthy; ``<run>.props`` (m, 12): gyro
    bias, accel bias NED, position and velocity std; ``<run>.gps``: update_gps results) and
    ``log``: the typed outputs as JSON, one list per run."""
    params = load_params()
    home = Home(*params.home)
    runs = [_rest(home, params), _flight(home, params), _events(home), _align(home), _fc(home),
            _zero_delay(home)]
    out: dict[str, np.ndarray] = {}
    for run in runs:
        out.update(run.arrays())
    out["log"] = np.array(json.dumps({r.name: r.log for r in runs}, allow_nan=True))
    return out


def save(path: Path = PATH) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **generate())


if __name__ == "__main__":
    save()
    print(f"wrote {PATH} ({PATH.stat().st_size / 1024:.0f} kB)")
