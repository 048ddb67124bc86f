"""The offline closed loop: the nonlinear plant at 1 kHz with the flight control law at 250 Hz,
no network. Used by ``hil-sim`` and by tests; speaks no MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.law import Estimate, FlightControlLaw, Target
from controller.metrics import attitude_summary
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
        plus ``diverged`` and ``max_position_error_m``.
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
    landed = False
    diverged = False
    touchdown_t = None
    for k in range(n):
        t = k / CONTROL_HZ
        truth = Estimate.from_state(t, sim.x)
        est = truth if estimator is None else _estimate(estimator, sensors, sim, t)
        if noise is not None:
            p_, v_, q_, w_ = noise.apply(truth.pos_ned[None], truth.vel_ned[None],
                                         truth.quat[None], truth.rates[None])
            est = Estimate(t, p_[0], v_[0], q_[0], w_[0])
        mode = "idle" if (landed or (scenario.initial_state == "ground" and t < 1.0)) else (
            "fly" if scenario.mode == "fly" else "attitude")
        tgt_pos = hold
        if scenario.land_at is not None and t >= scenario.land_at and not landed:
            tgt_pos = np.array([hold[0], hold[1], 2.0])  # below the ground: descend until down
            if -sim.x[2] < 0.3 and abs(truth.vel_ned[2]) < 0.1:
                touchdown_t = touchdown_t if touchdown_t is not None else t
                if t - touchdown_t > 0.5:
                    landed = True
            else:
                touchdown_t = None
        cmd = law.update(est, Target(pos_ned=tgt_pos, yaw=yaw, mode=mode))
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
    rec.summary = summarize(rec, scenario, hold, diverged)
    return rec


def summarize(rec: FlightRecord, scenario: Scenario, hold: np.ndarray, diverged: bool) -> dict:
    """Figures of a flight: the attitude summary and position hold."""
    gust = scenario.gust_time if scenario.gust_time is not None else scenario.duration / 2
    d = rec.data
    s = attitude_summary(d[:, 0], d[:, 1], d[:, 2], d[:, 3], gust_time=gust,
                         actuators=d[:, 16:20])
    pos_err = np.linalg.norm(d[:, 7:10] - hold[None, :], axis=1)
    after = d[:, 0] >= gust
    # what the attitude loop answers for: attitude minus its setpoint (the outer loops lean the
    # vehicle into the wind; that lean is not an error of the attitude controller)
    track = np.abs(d[:, 1:4] - d[:, 4:7])
    track[:, 2] = np.abs((d[:, 3] - d[:, 6] + 180.0) % 360.0 - 180.0)
    for j, ax in enumerate(("roll", "pitch", "yaw")):
        s[f"peak_{ax}_tracking_error_deg"] = float(np.max(track[after, j])) if after.any() \
            else None
    s.update({
        "controller": rec.controller,
        "scenario": scenario.name,
        "diverged": bool(diverged),
        "max_position_error_m": float(np.max(pos_err[after])) if after.any() else None,
        "max_abs_attitude_deg": float(np.max(np.abs(d[:, 1:3]))) if len(d) else None,
    })
    return s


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
