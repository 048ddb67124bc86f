"""The flight computer (controller/flight_computer.py): one compiled step of estimator, land
detector and law.

- :class:`FlightComputer` equals, bit for bit, hil-fc's path before it (the estimator behind
  its hil-fc adapter, home at the first 3-D fix; the law behind ``TupleLawAdapter``: fly, and
  touchdown once the land detector finds ground contact; hil-fc's clipping and hold of the
  last command), written out below as :class:`TodaysPath`, on a sensor stream recorded from a
  closed loop (plant.sim.Simulator + plant.sensors.SensorSuite) that takes off, holds and
  lands;
- :class:`FlightComputerBatch` with N = 5 (different sensor seeds, one vehicle on truth)
  equals N single flight computers bit for bit;
- the edge cases: no estimate (the last command held), a non-finite sample, MPC_TILTMAX_AIR
  and MPC_XY_VEL_MAX changing the law.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import controller.flight_computer as fcm
from controller.design import make_law
from controller.estimator import Estimator
from controller.flight_computer import FlightComputer, FlightComputerBatch
from controller.land_detector import LandDetector
from controller.law import DESCENT_COMMANDED_M, N_LAW_STATE, _law_vehicle
from plant.frames import dcm
from plant.geodesy import Home, geodetic_to_ned
from plant.params import load_params
from plant.sensors import SensorConfig, SensorSuite
from plant.signals import Target
from plant.sim import Simulator
from plant.trim import resting_state

PARAMS = load_params()
HOME = Home(*PARAMS.home)
N_STEPS = 2300  # 9.2 s at 250 Hz: disarmed, spool-up, take-off, hold, descent, touchdown
ARM_STEP, LAND_STEP = 25, 1300


def _target(k: int) -> Target | None:
    if k < ARM_STEP:
        return None
    if k < LAND_STEP:
        return Target(np.array([0.0, 0.0, -1.5]), 0.0, 1.5, 0.7, 3.0)
    return Target(np.array([0.0, 0.0, 2.0]), 0.0, 1.5, 0.7, 3.0)  # below ground: land


class TodaysPath:
    """hil-fc's control step before the flight computer, written out as it was (issue 13): the
    estimator created at the first 3-D fix with its home there (``FlightControllerEstimator``),
    the law's kernel in mode fly, touchdown once the land detector has a stage
    (``TupleLawAdapter.update``), clipped, and a non-finite output or a missing estimate
    replaced by the last command (``LawAdapter``). Before those classes went, this stream was
    checked equal, step for step, to them too."""

    def __init__(self, law) -> None:
        self.law = law
        self.st = np.zeros(N_LAW_STATE)  # the law's state row (FlightControlLaw kept it)
        self.land = LandDetector(law.hover_throttle)
        self.est: Estimator | None = None
        self.last_estimate = None
        self.last = (0.0, 0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.st[:] = 0.0
        self.land.reset()
        self.last = (0.0, 0.0, 0.0, 0.0)

    def update_gps(self, gps) -> None:
        if gps.fix_type < 3:
            return
        if self.est is None:
            self.est = Estimator(Home(gps.lat_deg, gps.lon_deg, gps.alt_m))
        self.est.update_gps(gps)

    def step(self, t: float, imu, target):
        if self.est is not None:
            self.last_estimate = self.est.update_imu(imu)
        e = self.last_estimate
        if target is None:
            return (0.0, 0.0, 0.0, 0.0), e
        if e is None:
            return self.last, e
        land = self.land
        out = _law_vehicle(e.pos_ned, e.vel_ned, e.quat, e.rates, target.pos_ned,
                           float(target.yaw), 3 if land.stage else 1,
                           float(target.climb_rate_max), float(target.descent_rate_max),
                           float(target.max_speed), self.law._cfg, self.st)
        descending = target.pos_ned[2] - e.pos_ned[2] > DESCENT_COMMANDED_M
        if descending or land.stage:
            land.update(t, e.pos_ned, e.vel_ned, e.rates, out[0], descending)
        thr, roll, pitch, yaw = map(float, out)
        clipped = (min(1.0, max(0.0, thr)), min(1.0, max(-1.0, roll)),
                   min(1.0, max(-1.0, pitch)), min(1.0, max(-1.0, yaw)))
        if not all(map(math.isfinite, out)):
            return self.last, e
        self.last = clipped
        return clipped, e


@pytest.fixture(scope="module")
def law_doc(paper_gains):
    return paper_gains[0]


def _record(law_doc, seed: int = 3):
    """A closed loop flown by :class:`TodaysPath`: per step the time, the IMU reading, the fix
    (or None), the target, and what today's path answered (command, estimate, land stage)."""
    law = make_law(law_doc, "h2hinf")
    path = TodaysPath(law)
    sim = Simulator(PARAMS, resting_state(PARAMS))
    sensors = SensorSuite(SensorConfig(), HOME, seed=seed)
    u = np.zeros(4)
    stream = []
    for k in range(N_STEPS):
        t = k * 0.004
        x = sim.x
        vel_ned = dcm(x[6:10]) @ x[3:6]
        fix = sensors.gps(t, x[0:3], vel_ned)
        imu = sensors.imu(t, x[6:10], x[10:13], sim.specific_force(), x[0:3], vel_ned)
        if fix is not None:
            path.update_gps(fix)
        if k == ARM_STEP:
            path.reset()
        target = _target(k)
        cmd, est = path.step(t, imu, target)
        stream.append((t, imu, fix, target, cmd,
                       None if est is None else np.concatenate(
                           [[est.t], est.pos_ned, est.vel_ned, est.quat, est.rates]),
                       path.land.stage))
        u = np.array(cmd)
        sim.step(u, n=4)
    return stream


@pytest.fixture(scope="module")
def stream(law_doc):
    return _record(law_doc)


def _fly_fc(fc: FlightComputer, stream, home_from_first_fix: bool = True):
    out = []
    origin = None
    for k, (_t, imu, fix, target, *_rest) in enumerate(stream):
        if fix is not None and fix.fix_type >= 3:
            if origin is None:
                origin = Home(fix.lat_deg, fix.lon_deg, fix.alt_m)
            fc.update_gps(fix, geodetic_to_ned(origin, fix.lat_deg, fix.lon_deg, fix.alt_m))
        if k == ARM_STEP:
            fc.reset()
        o = fc.step(imu, target).copy()
        out.append(o)
    return out


def test_flight_computer_equals_todays_path(law_doc, stream):
    fc = FlightComputer(make_law(law_doc, "h2hinf"))
    outs = _fly_fc(fc, stream)
    stages = set()
    airborne = False
    for (_t, _imu, _fix, _target, cmd, est, stage), o in zip(stream, outs, strict=True):
        assert tuple(o[fcm.OUT_U:fcm.OUT_U + 4]) == cmd
        if est is None:
            assert o[fcm.OUT_HAVE_EST] == 0.0
        else:
            assert o[fcm.OUT_HAVE_EST] == 1.0
            assert np.array_equal(o[fcm.OUT_EST:fcm.OUT_EST + 14], est)
            airborne |= est[3] < -1.0
        assert o[fcm.OUT_LAND_STAGE] == stage
        stages.add(stage)
    # the stream exercises what it should: the estimate, a take-off, a touchdown's stages
    assert airborne and stages == {0, 1, 2, 3}, stages


def _imu_vector(imu) -> np.ndarray:
    return np.concatenate([imu.gyro, imu.accel, imu.mag, [imu.pressure_alt, imu.abs_pressure,
                                                         imu.temperature]])


def test_batch_equals_single_flight_computers(law_doc):
    """N = 5: four sensor seeds on the estimator, and one vehicle on truth; each row of the
    batch equals a FlightComputer fed the same, bit for bit."""
    law = make_law(law_doc, "h2hinf")
    seeds = (1, 2, 5, 9)
    streams = [_record(law_doc, seed)[:400] for seed in seeds]
    n = len(seeds) + 1
    batch = FlightComputerBatch(law, n)
    batch.cfg[-1, fcm.FCC_SOURCE] = fcm.SOURCE_TRUTH
    singles = [FlightComputer(law) for _ in seeds] + [FlightComputer(law, source="truth")]
    origins: list[Home | None] = [None] * n
    rng = np.random.default_rng(0)
    for k in range(400):
        t = np.full(n, k * 0.004)
        imu = np.zeros((n, fcm.N_IMU))
        target = np.zeros((n, fcm.N_TARGET))
        modes = np.full(n, fcm.MODE_OFF)
        truth = np.concatenate([[k * 0.004], rng.normal(size=3), rng.normal(size=3),
                                [1.0, 0.0, 0.0, 0.0], rng.normal(size=3) * 0.1])
        for i in range(n):
            t_i, reading, fix, tgt, *_ = streams[min(i, len(seeds) - 1)][k]
            if fix is not None and i < len(seeds):
                if origins[i] is None:
                    origins[i] = Home(fix.lat_deg, fix.lon_deg, fix.alt_m)
                    batch.start_estimator(i, origins[i])
                pos = geodetic_to_ned(origins[i], fix.lat_deg, fix.lon_deg, fix.alt_m)
                singles[i].update_gps(fix, pos)
                g = batch.gps[i]
                g[fcm.GPS_T] = fix.time_s
                g[fcm.GPS_POS:fcm.GPS_POS + 3] = pos
                g[fcm.GPS_VEL:fcm.GPS_VEL + 3] = fix.vel_ned
                g[fcm.GPS_EPH:] = (fix.eph_m, fix.epv_m, fix.fix_type, fix.satellites_visible)
                batch.has_gps[i] = True
            imu[i] = _imu_vector(reading)
            if tgt is not None:
                target[i] = (*tgt.pos_ned, tgt.yaw, tgt.climb_rate_max, tgt.descent_rate_max,
                             tgt.max_speed)
                modes[i] = fcm.MODE_FLY
        est = types_truth(truth)
        singles[-1].update_truth(est)
        batch.truth[-1] = truth
        batch.st[-1, fcm.FC_HAVE_TRUTH] = 1.0
        if k == ARM_STEP:
            batch.reset()
            for s in singles:
                s.reset()
        out = batch.step(t, imu, target, modes)
        for i, s in enumerate(singles):
            tgt = streams[min(i, len(seeds) - 1)][k][3]
            o = s.step(np.concatenate([[t[i]], imu[i]]), tgt)
            assert np.array_equal(out[i], o, equal_nan=True), (k, i)
    assert batch.out[:, fcm.OUT_HAVE_EST].all()
    assert not np.array_equal(batch.out[0], batch.out[1])  # the seeds differ


def types_truth(v: np.ndarray):
    from plant.signals import Estimate

    e = Estimate(float(v[0]), v[1:4], v[4:7], v[7:11], v[11:14])
    return type("T", (), {"time_s": e.t, "pos_ned": e.pos_ned, "vel_ned": e.vel_ned,
                          "quat": e.quat, "rates": e.rates})()


def test_no_estimate_holds_the_last_command_and_non_finite_samples_are_counted(law_doc):
    law = make_law(law_doc, "h2hinf")
    fc = FlightComputer(law)
    imu = np.concatenate([[0.0], np.zeros(3), [0.0, 0.0, -9.80665], [0.2, 0.0, 0.4],
                          [488.0, 954.6, 11.8]])
    out = fc.step(imu, _target(ARM_STEP))
    assert out[fcm.OUT_STATUS] == fcm.STATUS_NO_ESTIMATE and fc.estimate() is None
    assert fc.counts["no_estimate"] == 1 and not fc.healthy()
    fc.start_estimator(HOME)
    imu[0] = 0.004
    fc.step(imu, _target(ARM_STEP))
    assert fc.estimate() is not None and fc.out[fcm.OUT_STATUS] == fcm.STATUS_RAN
    bad = imu.copy()
    bad[0] = 0.008
    bad[1] = math.nan  # gyro: the sample rejected, the estimate kept
    before = fc.estimate()
    fc.step(bad, _target(ARM_STEP))
    assert fc.rejected["gyro_nonfinite"] == 1
    assert np.array_equal(fc.estimate().quat, before.quat)
    bad[1] = 0.0
    bad[0] = 0.012
    bad[7] = math.inf  # magnetometer: only it skipped
    fc.step(bad, _target(ARM_STEP))
    assert fc.rejected["mag_nonfinite"] == 1 and fc.estimate().t == 0.012


def test_tilt_and_speed_limits_are_parameters(law_doc):
    """MPC_TILTMAX_AIR (deg) bounds the tilt setpoint, MPC_XY_VEL_MAX (m/s) the horizontal
    speed: both change the law's step."""
    law = make_law(law_doc, "h2hinf")
    names = {t.name: t for t in FlightComputer(law).tunables()}
    assert names["MPC_TILTMAX_AIR"].default == pytest.approx(25.0)
    assert names["MPC_XY_VEL_MAX"].default == 3.0
    far = Target(np.array([100.0, 0.0, -5.0]), 0.0, 1.0, 0.7, 10.0)

    def fly(**params):
        fc = FlightComputer(law, source="truth")
        for k, v in params.items():
            fc.set_param(k, v)
        fc.update_truth(types_truth(np.concatenate([[0.0], [0.0, 0.0, -5.0], np.zeros(3),
                                                    [1.0, 0.0, 0.0, 0.0], np.zeros(3)])))
        sp = []
        for k in range(500):
            fc.step(np.concatenate([[k * 0.004], np.zeros(fcm.N_IMU)]), far)
            sp.append(fc.attitude_setpoint()[1])
        return np.array(sp)

    default, tilted, slow = fly(), fly(MPC_TILTMAX_AIR=20.0), fly(MPC_XY_VEL_MAX=1.0)
    assert -default.min() == pytest.approx(math.radians(25.0))
    assert -tilted.min() == pytest.approx(math.radians(20.0))
    assert not np.array_equal(default, slow)
    with pytest.raises(KeyError):
        FlightComputer(law).set_param("MPC_NOPE", 1.0)
