"""The flight control law: the H2/H-infinity attitude state feedback of the paper (eq. 31) inside
altitude and horizontal position/velocity loops, a mixer to the saucer's four channels with
saturation and anti-windup, and a PID baseline with the same interface.

Channel map (the MAVLink HIL_ACTUATOR_CONTROLS one): throttle 0..1, roll, pitch, yaw vanes
-1..1 of full deflection. Runs at 250 Hz (``dt = 0.004`` s) on an estimate or on ground truth.

The attitude loop acts on the design state (controller/design.py)::

    x = [phi_e, theta_e, psi_e, p, q, r, int phi_e, int theta_e, int psi_e]

with ``*_e`` the attitude error to the setpoint (rad) and ``u = K x`` (eq. 31) the vane commands
about their hover trim. The outer loops are classical cascades, as on PX4: position error to a
velocity setpoint, velocity error to an acceleration, acceleration to a tilt setpoint and a
throttle; the paper designs only the attitude loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

N_ATT_STATES = 9
ATT_STATE_NAMES = ("phi_err", "theta_err", "psi_err", "p", "q", "r",
                   "int_phi_err", "int_theta_err", "int_psi_err")


@dataclass(frozen=True)
class Estimate:
    """Vehicle state as the flight controller knows it (NED, body FRD, SI)."""

    t: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    quat: np.ndarray
    rates: np.ndarray

    @staticmethod
    def from_state(t: float, x: np.ndarray) -> Estimate:
        """Ground truth from a plant state vector (plant/state.py)."""
        from plant.frames import dcm

        r = dcm(x[6:10])
        return Estimate(t, x[0:3].copy(), r @ x[3:6], x[6:10].copy(), x[10:13].copy())


@dataclass(frozen=True)
class Target:
    """What the vehicle should do.

    ``mode``: ``"idle"`` (on the ground, rotor stopped), ``"fly"`` (hold ``pos_ned`` and
    ``yaw``, approaching them within the speed limits) or ``"attitude"`` (hold level attitude
    at ``yaw`` and altitude ``pos_ned[2]``, no horizontal position loop: the paper's setting).
    Speeds in m/s.
    """

    pos_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    mode: str = "fly"
    max_climb: float = 1.0
    max_descent: float = 0.7
    max_speed: float = 3.0


@dataclass(frozen=True)
class Command:
    """Actuator command, normalized, and what limited it."""

    throttle: float
    roll: float
    pitch: float
    yaw: float
    saturated: tuple[bool, bool, bool, bool] = (False, False, False, False)
    attitude_setpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def as_array(self) -> np.ndarray:
        return np.array([self.throttle, self.roll, self.pitch, self.yaw])


@dataclass
class OuterLoopGains:
    """Gains of the position, velocity and altitude loops (SI units, per second)."""

    pos_p: float = 0.6  # (m/s)/m
    vel_p: float = 1.0  # (m/s^2)/(m/s)
    vel_i: float = 0.15  # (m/s^2)/m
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


MODES = ("idle", "fly", "attitude")
_MODE_CODE = {"idle": 0, "fly": 1, "attitude": 2}


@njit(cache=True, error_model="numpy")
def _law_kernel(pos, vel, quat, rates, tpos, tyaw, mode, lim, og, K, trim, drives, int_limit,
                hover, g0, dt, xi, vel_int, vz_int, saturated, u, sat, att_sp):
    """The control law for N vehicles (state arrays updated in place). ``lim`` = (max climb,
    max descent, max speed) m/s; ``og`` = outer-loop gains in OuterLoopGains order."""
    pos_p, vel_p, vel_i, alt_p, vz_p, vz_i, max_tilt, max_az, clearance, tilt_rate = (
        og[0], og[1], og[2], og[3], og[4], og[5], og[6], og[7], og[8], og[9])
    slew = tilt_rate * dt
    for i in range(pos.shape[0]):
        qw, qx, qy, qz = quat[i, 0], quat[i, 1], quat[i, 2], quat[i, 3]
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        sp = min(1.0, max(-1.0, 2.0 * (qw * qy - qz * qx)))
        pitch = math.asin(sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        airborne = -pos[i, 2] > clearance
        # altitude loop: NED down error -> climb rate setpoint -> vertical acceleration
        vz_sp = min(lim[1], max(-lim[0], alt_p * (tpos[i, 2] - pos[i, 2])))
        evz = vz_sp - vel[i, 2]
        if airborne:
            vz_int[i] = min(2.0, max(-2.0, vz_int[i] + evz * dt))
        a_down = min(max_az, max(-max_az, vz_p * evz + vz_i * vz_int[i]))
        # horizontal loops: position -> velocity -> acceleration -> tilt setpoint
        an = 0.0
        ae = 0.0
        if mode == 1 and airborne:
            vn = pos_p * (tpos[i, 0] - pos[i, 0])
            ve = pos_p * (tpos[i, 1] - pos[i, 1])
            spd = math.sqrt(vn * vn + ve * ve)
            if spd > lim[2]:
                vn *= lim[2] / spd
                ve *= lim[2] / spd
            en = vn - vel[i, 0]
            ee = ve - vel[i, 1]
            vel_int[i, 0] = min(3.0, max(-3.0, vel_int[i, 0] + en * dt))
            vel_int[i, 1] = min(3.0, max(-3.0, vel_int[i, 1] + ee * dt))
            an = vel_p * en + vel_i * vel_int[i, 0]
            ae = vel_p * ee + vel_i * vel_int[i, 1]
        cy = math.cos(yaw)
        sy = math.sin(yaw)
        a_fwd = cy * an + sy * ae
        a_right = -sy * an + cy * ae
        g_eff = g0 - a_down
        theta_sp = min(max_tilt, max(-max_tilt, -math.atan2(a_fwd, g_eff)))
        phi_sp = min(max_tilt, max(-max_tilt, math.atan2(a_right * math.cos(theta_sp), g_eff)))
        # slew-limit the tilt setpoints (the previous ones are kept in att_sp): a step of the
        # outer loops must not drive the vanes into their stops
        phi_sp = min(att_sp[i, 0] + slew, max(att_sp[i, 0] - slew, phi_sp))
        theta_sp = min(att_sp[i, 1] + slew, max(att_sp[i, 1] - slew, theta_sp))
        yaw_sp = tyaw[i]
        # attitude loop: u = trim + K x, x = [attitude - setpoint, rates, integrals]
        e0 = roll - phi_sp
        e1 = pitch - theta_sp
        e2 = (yaw - yaw_sp + math.pi) % (2.0 * math.pi) - math.pi
        if airborne:
            for j in range(3):
                blocked = False
                for k in range(3):
                    if drives[k, j] and saturated[i, k]:
                        blocked = True
                if not blocked:
                    e = e0 if j == 0 else (e1 if j == 1 else e2)
                    xi[i, j] = min(int_limit, max(-int_limit, xi[i, j] + e * dt))
        for k in range(3):
            v = (trim[k] + K[k, 0] * e0 + K[k, 1] * e1 + K[k, 2] * e2
                 + K[k, 3] * rates[i, 0] + K[k, 4] * rates[i, 1] + K[k, 5] * rates[i, 2]
                 + K[k, 6] * xi[i, 0] + K[k, 7] * xi[i, 1] + K[k, 8] * xi[i, 2])
            saturated[i, k] = abs(v) >= 1.0
            sat[i, k + 1] = saturated[i, k]
            u[i, k + 1] = min(1.0, max(-1.0, v))
        # throttle: thrust ~ throttle^2 about hover; divide out the tilt
        tilt_cos = max(0.5, math.cos(roll) * math.cos(pitch))
        ratio = max(0.0, (g0 - a_down) / g0 / tilt_cos)
        thr = hover * math.sqrt(ratio)
        sat[i, 0] = thr >= 1.0
        u[i, 0] = min(1.0, max(0.0, thr))
        att_sp[i, 0] = phi_sp
        att_sp[i, 1] = theta_sp
        att_sp[i, 2] = yaw_sp


class FlightControlLaw:
    """Attitude law inside the altitude and position loops, with the mixer.

    One implementation (a compiled kernel) for one vehicle (:meth:`update`) and for N vehicles
    at once (:meth:`update_batch`, used by Monte Carlo campaigns): the single call is the batch
    of one.

    Parameters
    ----------
    attitude : :class:`StateFeedbackAttitude` or :class:`PidAttitude`
    hover_throttle : throttle (0..1) of the hover trim
    gravity : m/s^2
    gains : outer-loop gains
    dt : control period (s), 1/250 by default
    """

    def __init__(self, attitude: StateFeedbackAttitude, hover_throttle: float,
                 gravity: float = 9.80665, gains: OuterLoopGains | None = None,
                 dt: float = 1.0 / 250.0) -> None:
        if not 0.0 < hover_throttle < 1.0:
            raise ValueError(f"hover throttle must be in (0, 1), got {hover_throttle}")
        self.attitude = attitude
        self.hover_throttle = float(hover_throttle)
        self.g = float(gravity)
        self.gains = gains or OuterLoopGains()
        g = self.gains
        self._og = np.array([g.pos_p, g.vel_p, g.vel_i, g.alt_p, g.vz_p, g.vz_i, g.max_tilt,
                             g.max_accel_z, g.ground_clearance, g.max_tilt_rate])
        self.dt = float(dt)
        self._n = 0
        self.reset(1)

    @property
    def name(self) -> str:
        return self.attitude.name

    def reset(self, n: int | None = None) -> None:
        """Clear every integrator (at take-off, after landing) for ``n`` vehicles."""
        n = self._n if n is None else n
        self._n = n
        self.xi = np.zeros((n, 3))
        self._vel_int = np.zeros((n, 2))
        self._vz_int = np.zeros(n)
        self._saturated = np.zeros((n, 3), dtype=np.bool_)
        self._u = np.zeros((n, 4))
        self._sat = np.zeros((n, 4), dtype=np.bool_)
        self._sp = np.zeros((n, 3))
        self._tpos = np.zeros((n, 3))
        self._tyaw = np.zeros(n)
        self._pos = np.zeros((n, 3))
        self._vel = np.zeros((n, 3))
        self._quat = np.zeros((n, 4))
        self._rates = np.zeros((n, 3))

    def update(self, est: Estimate, target: Target) -> Command:
        """One control step for one vehicle."""
        if self._n != 1:
            self.reset(1)
        if target.mode not in MODES:
            raise ValueError(f"unknown mode {target.mode!r}; expected one of {MODES}")
        if target.mode == "idle":
            self.reset(1)
            return Command(0.0, 0.0, 0.0, 0.0)
        self._pos[0] = est.pos_ned
        self._vel[0] = est.vel_ned
        self._quat[0] = est.quat
        self._rates[0] = est.rates
        self._tpos[0] = target.pos_ned
        self._tyaw[0] = target.yaw
        self._run(self._pos, self._vel, self._quat, self._rates, self._tpos, self._tyaw,
                  target.mode, target.max_climb, target.max_descent, target.max_speed)
        u, s, a = self._u[0], self._sat[0], self._sp[0]
        return Command(float(u[0]), float(u[1]), float(u[2]), float(u[3]),
                       (bool(s[0]), bool(s[1]), bool(s[2]), bool(s[3])),
                       (float(a[0]), float(a[1]), float(a[2])))

    def _run(self, pos, vel, quat, rates, tpos, tyaw, mode, max_climb, max_descent, max_speed):
        att = self.attitude
        _law_kernel(pos, vel, quat, rates, tpos, tyaw, _MODE_CODE[mode],
                    np.array([max_climb, max_descent, max_speed], dtype=float), self._og,
                    att.K, att.trim, att.drives, att.int_limit, self.hover_throttle, self.g,
                    self.dt, self.xi, self._vel_int, self._vz_int, self._saturated, self._u,
                    self._sat, self._sp)

    def update_batch(self, pos, vel, quat, rates, target_pos, target_yaw, mode="fly",
                     max_climb=1.0, max_descent=0.7, max_speed=3.0):
        """One control step for N vehicles (arrays with a leading axis N).

        Returns
        -------
        u : (N, 4) commands (throttle 0..1, vanes -1..1)
        saturated : (N, 4) bool, the command was clipped
        attitude_setpoint : (N, 3) roll, pitch, yaw setpoints (rad)
        """
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        n = pos.shape[0]
        if n != self._n:
            self.reset(n)
        if mode == "idle":
            self.reset(n)
            return np.zeros((n, 4)), np.zeros((n, 4), dtype=bool), np.zeros((n, 3))
        f = np.ascontiguousarray
        self._run(f(pos, float), f(vel, float), f(quat, float), f(rates, float),
                  f(np.broadcast_to(np.asarray(target_pos, float), (n, 3))),
                  f(np.broadcast_to(np.asarray(target_yaw, float), (n,))), mode, max_climb,
                  max_descent, max_speed)
        return self._u.copy(), self._sat.copy(), self._sp.copy()


class TupleLawAdapter:
    """The law behind the duck-typed interface of ``hil-fc`` (hil/fc_process.py):
    ``update(t_s, estimate, target) -> (throttle, roll, pitch, yaw)`` with the flight state
    machine's target (``pos_ned``, ``yaw``, ``climb_rate_max``, ``descent_rate_max``)."""

    def __init__(self, law: FlightControlLaw) -> None:
        self.law = law
        self.last: Command | None = None
        # compile the kernel now, not in the first control step of a flight
        law.update(Estimate(0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]),
                            np.zeros(3)), Target())
        law.reset(1)

    @property
    def name(self) -> str:
        return self.law.name

    def reset(self) -> None:
        self.law.reset(1)

    def update(self, t_s: float, estimate, target) -> tuple[float, float, float, float]:
        est = Estimate(t_s, np.asarray(estimate.pos_ned, float),
                       np.asarray(estimate.vel_ned, float), np.asarray(estimate.quat, float),
                       np.asarray(estimate.rates, float))
        tgt = Target(pos_ned=np.asarray(target.pos_ned, float), yaw=float(target.yaw),
                     mode="fly", max_climb=float(target.climb_rate_max),
                     max_descent=float(target.descent_rate_max),
                     max_speed=float(getattr(target, "max_speed", Target.max_speed)))
        self.last = self.law.update(est, tgt)
        c = self.last
        return (c.throttle, c.roll, c.pitch, c.yaw)


def make_law(gains_path: str | None = None, kind: str | None = None) -> TupleLawAdapter:
    """The project's flight control law for ``hil-fc`` from a gains file.

    ``gains_path`` defaults to ``$SAUCER_GAINS`` or ``saucer_gains.json``; when the file does not
    exist the design is run now (as ``hil-design`` would) and written there. ``kind`` is
    ``"h2hinf"`` (default, or ``$SAUCER_CONTROLLER``) or ``"pid"``.
    """
    import os
    from pathlib import Path

    from controller.design import (
        design_attitude,
        gains_document,
        load_gains,
        write_json_atomic,
    )
    from controller.design import make_law as law_from_doc
    from plant.params import load_params

    path = Path(gains_path or os.environ.get("SAUCER_GAINS", "saucer_gains.json"))
    kind = kind or os.environ.get("SAUCER_CONTROLLER", "h2hinf")
    if path.exists():
        doc = load_gains(path)
    else:
        params = load_params()
        doc = gains_document(design_attitude(params), params)
        write_json_atomic(path, doc)
    return TupleLawAdapter(law_from_doc(doc, kind))
