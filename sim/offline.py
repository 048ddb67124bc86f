"""The offline closed loop: the nonlinear plant at 1 kHz with the flight control law at 250 Hz,
no network. Used by ``hil-sim`` and by tests; speaks no MAVLink.

A flight from the ground is flown as ``hil-fc`` flies it: the flight state machine
(controller/modes.py, with hil-fc's default parameters) is armed, commanded to take
off (1 s after the start) and to land (at the scenario's ``land_at``), and the law runs behind
the same adapter (``controller.law.TupleLawAdapter``: take-off spool-up, the land detector's
touchdown), on the target the state machine gives, reset when the take-off starts. A hover
start holds its point (or its attitude) with the law alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.law import Command, Estimate, FlightControlLaw, Target, TupleLawAdapter
from controller.metrics import attitude_summary, position_summary
from plant.frames import euler_to_quat, quat_to_euler
from plant.params import SaucerParams
from plant.scenario import Scenario
from plant.sim import Simulator
from plant.trim import resting_state, trim

CONTROL_HZ = 250
PHYSICS_HZ = 1000

COLUMNS = ("t", "roll_deg", "pitch_deg", "yaw_deg", "roll_sp_deg", "pitch_sp_deg", "yaw_sp_deg",
           "pn", "pe", "pd", "vn", "ve", "vd", "p", "q", "r", "throttle", "roll_vane",
           "pitch_vane", "yaw_vane", "wind_n", "wind_e", "wind_d", "rotor_rpm")
UNITS = ("s", "deg", "deg", "deg", "deg", "deg", "deg", "m", "m", "m", "m/s", "m/s", "m/s",
         "rad/s", "rad/s", "rad/s", "1", "1", "1", "1", "m/s", "m/s", "m/s", "rpm")


@dataclass
class FlightRecord:
    """Time series of one flight (one row per control step), and its summary."""

    data: np.ndarray
    controller: str
    scenario: str
    summary: dict

    def column(self, name: str) -> np.ndarray:
        return self.data[:, COLUMNS.index(name)]

    def write_csv(self, path) -> None:
        header = ",".join(f"{c} [{u}]" for c, u in zip(COLUMNS, UNITS, strict=True))
        np.savetxt(path, self.data, delimiter=",", header=header, comments="", fmt="%.6g")


def initial_state(scenario: Scenario, design: SaucerParams) -> np.ndarray:
    """Initial plant state: the design model's hover trim at the scenario's altitude, with its
    initial roll, pitch and yaw, or resting on the ground."""
    yaw = math.radians(scenario.yaw_deg)
    if scenario.initial_state == "ground":
        return resting_state(design, yaw=yaw)
    tr = trim(design, altitude=scenario.altitude)
    x = tr.x.copy()
    x[6:10] = euler_to_quat(math.radians(scenario.roll_deg), math.radians(scenario.pitch_deg),
                            yaw)
    return x


def fly(scenario: Scenario, design: SaucerParams, law: FlightControlLaw,
        progress: Callable[[float], None] | None = None) -> FlightRecord:
    """Fly ``scenario`` with ``law`` on the nonlinear plant (perturbed as the scenario says).

    Parameters
    ----------
    scenario : what happens (initial state, wind, perturbation, duration)
    design : the design model's parameters (the plant is these, perturbed)
    law : the flight control law
    progress : called with the simulated time every simulated second

    Returns
    -------
    FlightRecord
        The time series at 250 Hz and the summary of :func:`controller.metrics.attitude_summary`
        (settling against the setpoint and against the final value) and
        :func:`controller.metrics.position_summary`, both up to the land command, plus
        ``diverged``.
    """
    plant_params = scenario.plant_params(design)
    x0 = initial_state(scenario, design)
    sim = Simulator(plant_params, x0, wind=scenario.make_wind(), dt=1.0 / PHYSICS_HZ)
    sub = PHYSICS_HZ // CONTROL_HZ
    n = int(round(scenario.duration * CONTROL_HZ))
    hold = x0[0:3].copy()
    if scenario.initial_state == "ground":
        hold[2] = -scenario.altitude
    yaw = math.radians(scenario.yaw_deg)
    estimator, sensors = None, None
    if scenario.estimator == "sensors":
        estimator, sensors = _make_estimation(scenario, plant_params)
    noise = None
    if scenario.estimator == "truth_noise":
        from plant.truth_noise import TruthNoise

        noise = TruthNoise([scenario.sensor_seed], **scenario.truth_noise)
    data = np.full((n, len(COLUMNS)), np.nan)
    law.reset(1)
    diverged = False
    flight = _GroundFlight(law, scenario, yaw) if scenario.initial_state == "ground" else None
    for k in range(n):
        t = k / CONTROL_HZ
        truth = Estimate.from_state(t, sim.x)
        est = truth if estimator is None else _estimate(estimator, sensors, sim, t)
        if noise is not None:
            p_, v_, q_, w_ = noise.apply(truth.pos_ned[None], truth.vel_ned[None],
                                         truth.quat[None], truth.rates[None])
            est = Estimate(t, p_[0], v_[0], q_[0], w_[0])
        if estimator is not None:  # as hil-fc tells its estimator (the state machine's state)
            estimator.in_air = flight.sm.state.in_air if flight is not None else True
        if flight is not None:
            cmd = flight.step(t, est)
        else:
            cmd = law.update(est, Target(pos_ned=hold, yaw=yaw,
                                         mode="fly" if scenario.mode == "fly" else "attitude"))
        u = cmd.as_array()
        sim.step(u, sub)
        e = quat_to_euler(sim.x[6:10])
        data[k] = (sim.t, *np.degrees(e), *np.degrees(cmd.attitude_setpoint), *sim.x[0:3],
                   *truth.vel_ned, *sim.x[10:13], *u, *sim.wind_ned,
                   sim.x[13] * 60 / (2 * math.pi))
        if not np.all(np.isfinite(sim.x)) or abs(e[0]) > 1.4 or abs(e[1]) > 1.4:
            diverged = True
            data = data[:k + 1]
            break
        if progress is not None and k % CONTROL_HZ == 0:
            progress(t)
    rec = FlightRecord(data=data, controller=law.name, scenario=scenario.name, summary={})
    if flight is not None and flight.hold is not None:
        hold = flight.hold
    rec.summary = summarize(rec, scenario, hold, diverged)
    return rec


def summarize(rec: FlightRecord, scenario: Scenario, hold: np.ndarray, diverged: bool) -> dict:
    """Figures of a flight: the attitude summary and position hold."""
    gust = scenario.gust_time if scenario.gust_time is not None else scenario.duration / 2
    d = rec.data
    if scenario.land_at is not None:  # the hover is scored; the landing is not a gust response
        d = d[d[:, 0] < scenario.land_at]
    # settled against the setpoint the attitude loop is given (the outer loops lean the vehicle
    # into the wind; that lean is not an error of the attitude controller) and, named apart,
    # against the attitude's final value
    s = attitude_summary(d[:, 0], d[:, 1], d[:, 2], d[:, 3], gust_time=gust,
                         actuators=d[:, 16:20], setpoint_deg=d[:, 4:7])
    s.update(position_summary(d[:, 0], d[:, 7:10], hold, gust_time=gust))
    s.update({
        "controller": rec.controller,
        "scenario": scenario.name,
        "diverged": bool(diverged),
        "max_abs_attitude_deg": float(np.max(np.abs(d[:, 1:3]))) if len(d) else None,
    })
    return s


TAKEOFF_AT_S = 1.0  # s after the start: the take-off command of a flight from the ground


class _GroundFlight:
    """A flight from the ground as hil-fc flies it: the state machine and the law's adapter."""

    def __init__(self, law: FlightControlLaw, scenario: Scenario, yaw: float) -> None:
        from controller.modes import FlightState, FlightStateMachine
        from controller.params import default_registry

        self.adapter = TupleLawAdapter(law)
        self.sm = FlightStateMachine(default_registry(), on_transition=self._on_transition)
        self._taking_off = FlightState.TAKING_OFF
        self.scenario = scenario
        self.yaw = yaw
        self._commanded: set[str] = set()
        self.hold: np.ndarray | None = None

    def _on_transition(self, tr) -> None:
        if tr.new is self._taking_off and tr.old is not self._taking_off:
            self.adapter.reset()  # as hil-fc does at each take-off

    def step(self, t: float, est: Estimate) -> Command:
        from controller.modes import Status

        sm, sc, done = self.sm, self.scenario, self._commanded
        status = Status(t, est.pos_ned, est.vel_ned, quat_to_euler(est.quat)[2], True, None)
        if "arm" not in done:
            done.add("arm")
            sm.arm(status)
        if "takeoff" not in done and t >= TAKEOFF_AT_S:
            done.add("takeoff")
            sm.takeoff(status, altitude_m=sc.altitude)
            self.hold = sm.point  # MIS_TAKEOFF point: the altitude above home (the c.g. at rest)
        if "land" not in done and sc.land_at is not None and t >= sc.land_at:
            done.add("land")
            sm.land(status)
        target = sm.target()
        cmd = Command(0.0, 0.0, 0.0, 0.0)
        if target is not None:
            self.adapter.update(t, est, target)
            cmd = self.adapter.law.last_command()
        sm.update(status)  # after the answer, as hil-fc makes its automatic transitions
        return cmd


def _make_estimation(scenario: Scenario, params: SaucerParams):
    from controller.estimator import Estimator
    from plant.geodesy import Home
    from plant.sensors import SensorConfig, SensorSuite

    home = Home(*params.home)
    cfg = (SensorConfig.from_dict(scenario.sensor_config) if scenario.sensor_noise
           else SensorConfig.noiseless(**scenario.sensor_config))
    return Estimator(home), SensorSuite(cfg, home, seed=scenario.sensor_seed)


def _estimate(estimator, sensors, sim: Simulator, t: float) -> Estimate:
    from plant.frames import dcm

    x = sim.x
    vel_ned = dcm(x[6:10]) @ x[3:6]
    fix = sensors.gps(t, x[0:3], vel_ned)
    if fix is not None:
        estimator.update_gps(fix)
    imu = sensors.imu(t, x[6:10], x[10:13], sim.specific_force(), x[0:3], vel_ned)
    return estimator.update_imu(imu)
