"""The flight control law: the H2/H-infinity attitude state feedback of the paper (eq. 31) inside
altitude and horizontal position/velocity loops, a mixer to the saucer's four channels with
saturation and anti-windup, and a PID baseline with the same interface.

Channels: plant.signals.ACTUATORS (throttle 0..1, roll, pitch, yaw vanes -1..1 of full
deflection). Runs at 250 Hz (``dt = 0.004`` s) on an estimate or on ground truth, inside the
flight computer (controller/flight_computer.py: one compiled step of estimator, land detector
and this law); :class:`FlightControlLaw` holds its configuration, :func:`_law_vehicle` is the
law itself.

The attitude loop acts on the design state (controller/design.py)::

    x = [phi_e, theta_e, psi_e, p, q, r, int phi_e, int theta_e, int psi_e]

with ``*_e`` the attitude error to the setpoint (rad) and ``u = K x`` (eq. 31) the vane commands
about their hover trim. The outer loops are classical cascades, as on PX4: position error to a
velocity setpoint, velocity error to an acceleration, acceleration to a tilt setpoint and a
throttle; the paper designs only the attitude loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from controller.spoolup import (
    COM_SPOOLUP_TIME_S,
    IDLE_THROTTLE_FRACTION,
    MAX_YAW_FEEDFORWARD,
    MPC_TKO_RAMP_T_S,
    RotorModel,
    default_rotor_model,
)
from plant import signals as _signals

Estimate = _signals.Estimate  # alias until tests/test_offline.py and tests/test_campaign.py move

N_ATT_STATES = 9
ATT_STATE_NAMES = ("phi_err", "theta_err", "psi_err", "p", "q", "r",
                   "int_phi_err", "int_theta_err", "int_psi_err")


@dataclass
class OuterLoopGains:
    """Gains of the position, velocity and altitude loops (SI units, per second)."""

    pos_p: float = 0.6  # (m/s)/m
    vel_p: float = 1.0  # (m/s^2)/(m/s)
    vel_i: float = 0.6  # (m/s^2)/m; integral of the velocity error, i.e. of the position error
    alt_p: float = 1.2  # (m/s)/m
    vz_p: float = 3.0  # (m/s^2)/(m/s)
    vz_i: float = 1.5  # (m/s^2)/m
    max_tilt: float = math.radians(25.0)
    max_tilt_rate: float = math.radians(15.0)  # rad/s slew of the roll/pitch setpoints
    max_accel_z: float = 4.0  # m/s^2
    ground_clearance: float = 0.35  # m above home below which integrators stay frozen


class StateFeedbackAttitude:
    """The H2/H-infinity attitude law u = K x about the vane trim (eq. 31), with integrator
    anti-windup (an integrator stops while a vane it drives is saturated).

    Parameters
    ----------
    K : (3, 9) gain on the design state :data:`ATT_STATE_NAMES`
    vane_trim : (3,) hover trim of the vane commands
    """

    name = "h2hinf"

    def __init__(self, K: np.ndarray, vane_trim: np.ndarray, int_limit: float = 0.5) -> None:
        K = np.asarray(K, dtype=float)
        if K.shape != (3, N_ATT_STATES) or not np.all(np.isfinite(K)):
            raise ValueError(f"attitude gain must be a finite 3 x {N_ATT_STATES} matrix, "
                             f"got shape {K.shape}")
        self.K = np.ascontiguousarray(K)
        self.trim = np.ascontiguousarray(vane_trim, dtype=float)
        self.int_limit = float(int_limit)
        # integrator i may run only while none of the vanes it drives is saturated
        self.drives = np.ascontiguousarray(
            np.abs(K[:, 6:9]) > 1e-9 * max(1.0, float(np.max(np.abs(K)))))


class PidAttitude(StateFeedbackAttitude):
    """PID baseline on each axis (the paper's prototype flew PID):
    vane = trim - kp e - ki int e - kd w, with e = attitude - setpoint.

    Gains in vane command (-1..1) per rad, per rad s and per rad/s. It is the diagonal case of
    the state feedback (same kernel, same anti-windup: an axis's integrator stops while its own
    vane is saturated).
    """

    name = "pid"

    def __init__(self, kp, ki, kd, vane_trim, int_limit: float = 0.5) -> None:
        K = np.hstack([-np.diag(np.asarray(kp, float)), -np.diag(np.asarray(kd, float)),
                       -np.diag(np.asarray(ki, float))])
        super().__init__(K, vane_trim, int_limit)


DESCENT_COMMANDED_M = 0.5  # target this far below the vehicle: a descent is commanded
_DESCENT_COMMANDED_M = DESCENT_COMMANDED_M  # (a global numba reads as a constant)

MODES = ("idle", "fly", "attitude", "touchdown")
_MODE_CODE = {"idle": 0, "fly": 1, "attitude": 2, "touchdown": 3}
# "touchdown": the land detector has found ground contact (controller/land_detector.py): level
# attitude setpoint, no horizontal loops, integrators held, throttle cut.

# Layout of the per-vehicle state row of the kernel (one float64 row per vehicle): attitude
# integrators, velocity and climb-rate integrators, saturation flags, attitude setpoint, the
# commands and their saturation, the time spent spooling up on the ground, whether the vehicle
# has left the ground since the reset (0/1), the predicted rotor speed (rad/s).
_XI, _VEL_INT, _VZ_INT, _SATURATED, _ATT_SP, _U, _SAT = 0, 3, 5, 6, 9, 12, 16
_SPOOL, _FLOWN, _OMEGA = 20, 21, 22
N_LAW_STATE = 23
# Layout of the configuration vector: outer-loop gains (OuterLoopGains order), hover throttle,
# gravity, dt, integrator limit, K (3 x 9, row major), vane trim (3), drives (3 x 3, 0/1), then
# the spool-up (spool-up time, idle throttle, take-off ramp time) and the rotor model
# (controller/spoolup.py: inertia, motor lag, omega_max, shaft torque bound, hover speed, hover
# torque, yaw moment per unit yaw command in hover, largest yaw feed-forward).
_C_HOVER, _C_G, _C_DT, _C_INT_LIMIT, _C_K, _C_TRIM, _C_DRIVES = 10, 11, 12, 13, 14, 41, 44
_C_SPOOL_T, _C_IDLE, _C_RAMP_T = 53, 54, 55
_C_JR, _C_TAU_M, _C_WMAX, _C_TMAX, _C_W_HOVER, _C_Q_HOVER, _C_YAW_AUTH, _C_FF_MAX = (
    56, 57, 58, 59, 60, 61, 62, 63)
N_LAW_CONFIG = 64


@njit(cache=True, error_model="numpy")
def _law_vehicle(pos, vel, quat, rates, tpos, tyaw, mode, max_climb, max_descent, max_speed,
                 cfg, st):
    """The control law for one vehicle: the one implementation, run by the flight computer's
    step (controller/flight_computer.py ``fc_control``) for one vehicle or N.

    ``pos``, ``vel``, ``rates``, ``tpos`` (3,), ``quat`` (4,) and ``tyaw`` the inputs (float32,
    float64 or integer vectors, read as float64); ``mode`` a :data:`_MODE_CODE`; speeds m/s; ``cfg``
    the configuration vector and ``st`` the vehicle's state row (integrators, saturation, tilt
    setpoints in; commands out, updated in place; layouts above). Returns the commands
    (throttle, roll, pitch, yaw)."""
    if (pos.shape[0] != 3 or vel.shape[0] != 3 or quat.shape[0] != 4 or rates.shape[0] != 3
            or tpos.shape[0] != 3):
        raise ValueError("control law: position, velocity, rates and target need 3 components,"
                         " the quaternion 4")
    pos_p, vel_p, vel_i, alt_p, vz_p, vz_i, max_tilt, max_az, clearance, tilt_rate = (
        cfg[0], cfg[1], cfg[2], cfg[3], cfg[4], cfg[5], cfg[6], cfg[7], cfg[8], cfg[9])
    hover, g0, dt, int_limit = cfg[_C_HOVER], cfg[_C_G], cfg[_C_DT], cfg[_C_INT_LIMIT]
    slew = tilt_rate * dt
    f64 = np.float64  # (numba's float() keeps a float32 a float32)
    pn, pe, pd = f64(pos[0]), f64(pos[1]), f64(pos[2])
    veln, vele, veld = f64(vel[0]), f64(vel[1]), f64(vel[2])
    wx, wy, wz = f64(rates[0]), f64(rates[1]), f64(rates[2])
    tn, te, td = f64(tpos[0]), f64(tpos[1]), f64(tpos[2])
    qw, qx, qy, qz = f64(quat[0]), f64(quat[1]), f64(quat[2]), f64(quat[3])
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = min(1.0, max(-1.0, 2.0 * (qw * qy - qz * qx)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    touchdown = mode == 3
    # back on the ground under a commanded descent (the feet hold the attitude; the vanes,
    # fighting them, would only saturate): vanes neutral, as on a touchdown
    grounded = touchdown or (st[_FLOWN] != 0.0 and -pd <= clearance
                             and td - pd > _DESCENT_COMMANDED_M)
    airborne = -pd > clearance and not touchdown
    # a law reset in the air (a hover start) has no spool-up; its rotor is at speed
    started_airborne = airborne and st[_FLOWN] == 0.0 and st[_SPOOL] == 0.0
    if airborne:
        st[_FLOWN] = 1.0
    # altitude loop: NED down error -> climb rate setpoint -> vertical acceleration
    vz_sp = min(max_descent, max(-max_climb, alt_p * (td - pd)))
    evz = vz_sp - veld
    if airborne:
        st[_VZ_INT] = min(2.0, max(-2.0, st[_VZ_INT] + evz * dt))
    a_down = min(max_az, max(-max_az, vz_p * evz + vz_i * st[_VZ_INT]))
    # horizontal loops: position -> velocity -> acceleration -> tilt setpoint (none in
    # touchdown: the setpoints slew to level, as PX4 turns the horizontal thrust off)
    an = 0.0
    ae = 0.0
    if mode == 1 and airborne:
        vn = pos_p * (tn - pn)
        ve = pos_p * (te - pe)
        spd = math.sqrt(vn * vn + ve * ve)
        if spd > max_speed:
            vn *= max_speed / spd
            ve *= max_speed / spd
        en = vn - veln
        ee = ve - vele
        # anti-windup: the integral alone may ask for at most the tilt limit's acceleration,
        # and it stops growing while the demand it adds to is beyond that limit
        a_lim = g0 * math.tan(max_tilt)
        i_lim = a_lim / vel_i if vel_i > 0.0 else 0.0
        an = vel_p * en + vel_i * st[_VEL_INT]
        ae = vel_p * ee + vel_i * st[_VEL_INT + 1]
        if not (abs(an) >= a_lim and an * en > 0.0):
            st[_VEL_INT] = min(i_lim, max(-i_lim, st[_VEL_INT] + en * dt))
        if not (abs(ae) >= a_lim and ae * ee > 0.0):
            st[_VEL_INT + 1] = min(i_lim, max(-i_lim, st[_VEL_INT + 1] + ee * dt))
        an = vel_p * en + vel_i * st[_VEL_INT]
        ae = vel_p * ee + vel_i * st[_VEL_INT + 1]
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    a_fwd = cy * an + sy * ae
    a_right = -sy * an + cy * ae
    g_eff = g0 - a_down
    theta_sp = min(max_tilt, max(-max_tilt, -math.atan2(a_fwd, g_eff)))
    phi_sp = min(max_tilt, max(-max_tilt, math.atan2(a_right * math.cos(theta_sp), g_eff)))
    # slew-limit the tilt setpoints (the previous ones are kept in the state): a step of the
    # outer loops must not drive the vanes into their stops
    phi_sp = min(st[_ATT_SP] + slew, max(st[_ATT_SP] - slew, phi_sp))
    theta_sp = min(st[_ATT_SP + 1] + slew, max(st[_ATT_SP + 1] - slew, theta_sp))
    yaw_sp = f64(tyaw)
    # attitude loop: u = trim + K x, x = [attitude - setpoint, rates, integrals]
    e0 = roll - phi_sp
    e1 = pitch - theta_sp
    e2 = (yaw - yaw_sp + math.pi) % (2.0 * math.pi) - math.pi
    if airborne:
        for j in range(3):
            blocked = False
            for k in range(3):
                if cfg[_C_DRIVES + 3 * k + j] != 0.0 and st[_SATURATED + k] != 0.0:
                    blocked = True
            if not blocked:
                e = e0 if j == 0 else (e1 if j == 1 else e2)
                st[_XI + j] = min(int_limit, max(-int_limit, st[_XI + j] + e * dt))
    # throttle: thrust ~ throttle^2 about hover; divide out the tilt
    tilt_cos = max(0.5, math.cos(roll) * math.cos(pitch))
    ratio = max(0.0, (g0 - a_down) / g0 / tilt_cos)
    thr = hover * math.sqrt(ratio)
    if st[_FLOWN] == 0.0 and not touchdown:
        # spool-up from rest to idle, then the take-off ramp of the throttle ceiling to full
        st[_SPOOL] += dt
        tau = st[_SPOOL]
        idle = cfg[_C_IDLE]
        if tau < cfg[_C_SPOOL_T]:
            ceiling = idle * tau / cfg[_C_SPOOL_T]
        else:
            ceiling = idle + (1.0 - idle) * min(1.0, (tau - cfg[_C_SPOOL_T]) / cfg[_C_RAMP_T])
        thr = min(thr, ceiling)
    if touchdown:
        thr = 0.0
    st[_SAT] = 1.0 if thr >= 1.0 else 0.0
    thr = min(1.0, max(0.0, thr))
    st[_U] = thr
    # the rotor as the law models it: speed lag to this throttle within the shaft torque bound;
    # its predicted spin-up reaction on the body (inertia x spin-up) fed forward to the yaw
    # vanes, whose moment scales with the outflow's dynamic pressure, ~ rotor speed^2
    if started_airborne:
        st[_OMEGA] = thr * cfg[_C_WMAX]
    w = st[_OMEGA]
    w_rel = w / cfg[_C_W_HOVER]
    load = cfg[_C_Q_HOVER] * w_rel * w_rel
    w_dot = (thr * cfg[_C_WMAX] - w) / cfg[_C_TAU_M]
    w_dot = min((cfg[_C_TMAX] - load) / cfg[_C_JR], max((-cfg[_C_TMAX] - load) / cfg[_C_JR],
                                                          w_dot))
    st[_OMEGA] = max(0.0, w + w_dot * dt)
    yaw_ff = 0.0
    if not touchdown:
        yaw_ff = -cfg[_C_JR] * w_dot / (cfg[_C_YAW_AUTH] * max(0.1, w_rel * w_rel))
        yaw_ff = min(cfg[_C_FF_MAX], max(-cfg[_C_FF_MAX], yaw_ff))
    for k in range(3):
        r = _C_K + 9 * k
        v = (cfg[_C_TRIM + k] + cfg[r] * e0 + cfg[r + 1] * e1 + cfg[r + 2] * e2
             + cfg[r + 3] * wx + cfg[r + 4] * wy + cfg[r + 5] * wz
             + cfg[r + 6] * st[_XI] + cfg[r + 7] * st[_XI + 1] + cfg[r + 8] * st[_XI + 2])
        if k == 2:
            v += yaw_ff
        if grounded:
            v = 0.0
        s = 1.0 if abs(v) >= 1.0 else 0.0
        st[_SATURATED + k] = s
        st[_SAT + k + 1] = s
        st[_U + k + 1] = min(1.0, max(-1.0, v))
    st[_ATT_SP] = phi_sp
    st[_ATT_SP + 1] = theta_sp
    st[_ATT_SP + 2] = yaw_sp
    return st[_U], st[_U + 1], st[_U + 2], st[_U + 3]


class FlightControlLaw:
    """Attitude law inside the altitude and position loops, with the mixer.

    Its configuration vector (``_cfg``, layout above), read by the one implementation, the
    compiled :func:`_law_vehicle`, which the flight computer (controller/flight_computer.py)
    runs for one vehicle or N. The gains, trim, gravity and period are read at construction.

    Parameters
    ----------
    attitude : :class:`StateFeedbackAttitude` or :class:`PidAttitude`
    hover_throttle : throttle (0..1) of the hover trim
    gravity : m/s^2
    gains : outer-loop gains
    dt : control period (s), 1/250 by default
    rotor : the rotor model of the spool-up's yaw feed-forward (controller/spoolup.py);
        default: the paper's parameter file's
    spoolup_time : from rest to idle throttle at take-off (s, PX4's COM_SPOOLUP_TIME)
    takeoff_ramp_time : throttle ceiling from idle to full (s, PX4's MPC_TKO_RAMP_T)
    """

    def __init__(self, attitude: StateFeedbackAttitude, hover_throttle: float,
                 gravity: float = 9.80665, gains: OuterLoopGains | None = None,
                 dt: float = 1.0 / 250.0, rotor: RotorModel | None = None,
                 spoolup_time: float = COM_SPOOLUP_TIME_S,
                 takeoff_ramp_time: float = MPC_TKO_RAMP_T_S) -> None:
        if not 0.0 < hover_throttle < 1.0:
            raise ValueError(f"hover throttle must be in (0, 1), got {hover_throttle}")
        self.attitude = attitude
        self.hover_throttle = float(hover_throttle)
        self.g = float(gravity)
        self.gains = gains or OuterLoopGains()
        g = self.gains
        self.dt = float(dt)
        if not (spoolup_time > 0.0 and takeoff_ramp_time > 0.0):
            raise ValueError(f"spool-up and take-off ramp times must be positive, got "
                             f"{spoolup_time} and {takeoff_ramp_time} s")
        self.rotor = rotor or default_rotor_model()
        m = self.rotor
        self._cfg = np.concatenate([
            [g.pos_p, g.vel_p, g.vel_i, g.alt_p, g.vz_p, g.vz_i, g.max_tilt, g.max_accel_z,
             g.ground_clearance, g.max_tilt_rate],
            [self.hover_throttle, self.g, self.dt, attitude.int_limit],
            np.asarray(attitude.K, float).ravel(), np.asarray(attitude.trim, float).ravel(),
            np.asarray(attitude.drives, float).ravel(),
            [spoolup_time, IDLE_THROTTLE_FRACTION * self.hover_throttle, takeoff_ramp_time],
            [m.inertia, m.motor_time_constant, m.omega_max, m.max_motor_torque, m.omega_hover,
             m.torque_hover, m.yaw_moment_per_command, MAX_YAW_FEEDFORWARD],
        ]).astype(float)
        assert self._cfg.shape == (N_LAW_CONFIG,)

    @property
    def name(self) -> str:
        return self.attitude.name
