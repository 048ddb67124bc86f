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

from plant.frames import quat_to_euler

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
    max_accel_z: float = 4.0  # m/s^2
    ground_clearance: float = 0.35  # m above home below which integrators stay frozen


class StateFeedbackAttitude:
    """The H2/H-infinity attitude law u = K x about the vane trim (eq. 31), with integrator
    anti-windup (an integrator stops while a vane it drives is saturated).

    Works on ``N`` vehicles at once (arrays with a leading axis N); one vehicle is N = 1.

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
        self.K = K
        self.trim = np.asarray(vane_trim, dtype=float)
        self.int_limit = int_limit
        # integrator i may run only while none of the vanes it drives is saturated
        self._drives = np.abs(K[:, 6:9]) > 1e-9 * max(1.0, float(np.max(np.abs(K))))
        self.xi = np.zeros((1, 3))

    def reset(self, n: int | None = None) -> None:
        self.xi = np.zeros((n if n is not None else self.xi.shape[0], 3))

    def update(self, err: np.ndarray, rates: np.ndarray, dt: float, integrate: np.ndarray,
               saturated: np.ndarray) -> np.ndarray:
        """Vane commands (N, 3), unclipped, for ``err`` = attitude - setpoint (N, 3) in rad and
        body ``rates`` (N, 3) in rad/s; ``integrate`` (N,) enables the integrators and
        ``saturated`` (N, 3) flags the vanes at their stops in the last step."""
        if self.xi.shape[0] != err.shape[0]:
            self.reset(err.shape[0])
        blocked = (saturated[:, :, None] & self._drives[None, :, :]).any(axis=1)
        run = integrate[:, None] & ~blocked
        self.xi = np.where(run, np.clip(self.xi + err * dt, -self.int_limit, self.int_limit),
                           self.xi)
        x = np.concatenate([err, rates, self.xi], axis=1)
        return self.trim + x @ self.K.T


class PidAttitude:
    """PID baseline on each axis (the paper's prototype flew PID):
    vane = trim - kp e - ki int e - kd w, with e = attitude - setpoint.

    Gains in vane command (-1..1) per rad, per rad s and per rad/s. Batched like
    :class:`StateFeedbackAttitude`.
    """

    name = "pid"

    def __init__(self, kp, ki, kd, vane_trim, int_limit: float = 0.5) -> None:
        self.kp = np.asarray(kp, float)
        self.ki = np.asarray(ki, float)
        self.kd = np.asarray(kd, float)
        self.trim = np.asarray(vane_trim, float)
        self.int_limit = int_limit
        self.xi = np.zeros((1, 3))

    def reset(self, n: int | None = None) -> None:
        self.xi = np.zeros((n if n is not None else self.xi.shape[0], 3))

    def update(self, err, rates, dt, integrate, saturated) -> np.ndarray:
        if self.xi.shape[0] != err.shape[0]:
            self.reset(err.shape[0])
        run = integrate[:, None] & ~saturated
        self.xi = np.where(run, np.clip(self.xi + err * dt, -self.int_limit, self.int_limit),
                           self.xi)
        return self.trim - self.kp * err - self.ki * self.xi - self.kd * rates


MODES = ("idle", "fly", "attitude")


class FlightControlLaw:
    """Attitude law inside the altitude and position loops, with the mixer.

    One implementation for one vehicle (:meth:`update`) and for N vehicles at once
    (:meth:`update_batch`, used by Monte Carlo campaigns): the single call is the batch of one.

    Parameters
    ----------
    attitude : :class:`StateFeedbackAttitude` or :class:`PidAttitude`
    hover_throttle : throttle (0..1) of the hover trim
    gravity : m/s^2
    gains : outer-loop gains
    dt : control period (s), 1/250 by default
    """

    def __init__(self, attitude, hover_throttle: float, gravity: float = 9.80665,
                 gains: OuterLoopGains | None = None, dt: float = 1.0 / 250.0) -> None:
        if not 0.0 < hover_throttle < 1.0:
            raise ValueError(f"hover throttle must be in (0, 1), got {hover_throttle}")
        self.attitude = attitude
        self.hover_throttle = hover_throttle
        self.g = gravity
        self.gains = gains or OuterLoopGains()
        self.dt = dt
        self._n = 0
        self.reset(1)

    @property
    def name(self) -> str:
        return self.attitude.name

    def reset(self, n: int | None = None) -> None:
        """Clear every integrator (at take-off, after landing) for ``n`` vehicles."""
        n = self._n if n is None else n
        self._n = n
        self.attitude.reset(n)
        self._vel_int = np.zeros((n, 2))
        self._vz_int = np.zeros(n)
        self._saturated = np.zeros((n, 3), dtype=bool)

    def update(self, est: Estimate, target: Target) -> Command:
        """One control step for one vehicle."""
        if self._n != 1:
            self.reset(1)
        u, sat, att_sp = self.update_batch(
            est.pos_ned[None, :], est.vel_ned[None, :], np.asarray(est.quat)[None, :],
            est.rates[None, :], np.asarray(target.pos_ned, float)[None, :],
            np.array([target.yaw]), target.mode, target.max_climb, target.max_descent,
            target.max_speed)
        return Command(float(u[0, 0]), float(u[0, 1]), float(u[0, 2]), float(u[0, 3]),
                       tuple(bool(b) for b in sat[0]), tuple(float(a) for a in att_sp[0]))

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
        g = self.gains
        dt = self.dt
        euler = quat_to_euler(quat)
        roll, pitch, yaw = euler[:, 0], euler[:, 1], euler[:, 2]
        airborne = -pos[:, 2] > g.ground_clearance

        # altitude loop: NED down error -> climb rate setpoint -> vertical acceleration
        vz_sp = np.clip(g.alt_p * (target_pos[:, 2] - pos[:, 2]), -max_climb, max_descent)
        evz = vz_sp - vel[:, 2]
        self._vz_int = np.where(airborne, np.clip(self._vz_int + evz * dt, -2.0, 2.0),
                                self._vz_int)
        a_down = np.clip(g.vz_p * evz + g.vz_i * self._vz_int, -g.max_accel_z, g.max_accel_z)

        # horizontal loops: position -> velocity -> acceleration -> tilt setpoint
        if mode == "fly":
            v_sp = g.pos_p * (target_pos[:, 0:2] - pos[:, 0:2])
            sp = np.linalg.norm(v_sp, axis=1, keepdims=True)
            v_sp = v_sp * np.minimum(1.0, max_speed / np.maximum(sp, 1e-12))
            ev = v_sp - vel[:, 0:2]
            self._vel_int = np.where(airborne[:, None],
                                     np.clip(self._vel_int + ev * dt, -3.0, 3.0), self._vel_int)
            a_ne = np.where(airborne[:, None], g.vel_p * ev + g.vel_i * self._vel_int, 0.0)
        else:
            a_ne = np.zeros((n, 2))
        # rotate the horizontal acceleration into the heading frame; tilt to produce it
        cy, sy = np.cos(yaw), np.sin(yaw)
        a_fwd = cy * a_ne[:, 0] + sy * a_ne[:, 1]
        a_right = -sy * a_ne[:, 0] + cy * a_ne[:, 1]
        g_eff = self.g - a_down
        theta_sp = np.clip(-np.arctan2(a_fwd, g_eff), -g.max_tilt, g.max_tilt)
        phi_sp = np.clip(np.arctan2(a_right * np.cos(theta_sp), g_eff), -g.max_tilt, g.max_tilt)
        yaw_sp = np.broadcast_to(np.asarray(target_yaw, float), (n,))

        # attitude loop (the H2/H-infinity state feedback or the PID baseline)
        yaw_err = (yaw - yaw_sp + math.pi) % (2.0 * math.pi) - math.pi
        err = np.stack([roll - phi_sp, pitch - theta_sp, yaw_err], axis=1)
        vanes = self.attitude.update(err, rates, dt, airborne, self._saturated)
        self._saturated = np.abs(vanes) >= 1.0

        # throttle: thrust ~ throttle^2 about hover; divide out the tilt
        tilt_cos = np.maximum(0.5, np.cos(roll) * np.cos(pitch))
        ratio = np.maximum(0.0, (self.g - a_down) / self.g / tilt_cos)
        thr = self.hover_throttle * np.sqrt(ratio)
        u = np.empty((n, 4))
        u[:, 0] = np.clip(thr, 0.0, 1.0)
        u[:, 1:4] = np.clip(vanes, -1.0, 1.0)
        sat = np.concatenate([(thr >= 1.0)[:, None], self._saturated], axis=1)
        return u, sat, np.stack([phi_sp, theta_sp, yaw_sp], axis=1)
