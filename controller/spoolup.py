"""Take-off spool-up and the rotor's yaw feed-forward: what the control law knows of the rotor.

A take-off from rest spins the rotor up from zero; its reaction on the body (the rotor inertia
times its spin-up, plus the aerodynamic torque the stators do not recover) arrives while the
yaw vanes, in the rotor's own outflow, have little flow to act in. As PX4 does, the law spools
the rotor up to an idle speed first (``COM_SPOOLUP_TIME``), with the vehicle still held by its
feet's friction, then ramps the throttle ceiling to full over ``MPC_TKO_RAMP_T``, so the rotor
reaches hover speed slowly enough for the vanes; and it feeds the predicted spin-up reaction
forward to the yaw vanes, so the yaw feedback does not have to wait for a yaw error.

The law predicts the rotor speed from its own throttle commands with the plant's motor model
(first-order lag, shaft torque bounded; plant/components/rotor.py) and the design model's
parameters: no rotor speed sensor is needed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

COM_SPOOLUP_TIME_S = 1.0  # s, PX4's default: from rest to idle speed
MPC_TKO_RAMP_T_S = 3.0  # s, PX4's default take-off ramp: throttle ceiling idle -> full
IDLE_THROTTLE_FRACTION = 0.5  # idle throttle as a share of the hover throttle (thrust 25 %)
MAX_YAW_FEEDFORWARD = 0.5  # largest yaw vane feed-forward (share of full deflection)


@dataclass(frozen=True)
class RotorModel:
    """The rotor as the law models it (SI units).

    inertia : rotor inertia about its axis (kg m^2)
    motor_time_constant : first-order lag of the rotor speed to the throttle (s)
    omega_max : rotor speed at full throttle, unloaded (rad/s)
    max_motor_torque : bound on the motor's shaft torque (N m)
    omega_hover : rotor speed in hover (rad/s)
    torque_hover : aerodynamic torque on the rotor in hover (N m)
    yaw_moment_per_command : yaw moment of a unit yaw vane command in the hover outflow (N m)
    """

    inertia: float
    motor_time_constant: float
    omega_max: float
    max_motor_torque: float
    omega_hover: float
    torque_hover: float
    yaw_moment_per_command: float

    @staticmethod
    def from_params(params) -> RotorModel:
        """The model of a parameter set (``plant.params.SaucerParams``), at its hover trim."""
        from plant.components.rotor import rotor_flow
        from plant.components.vanes import vane_loads
        from plant.params import P_DMAX, P_JR, P_TAU_M, P_TMAX, P_WMAX
        from plant.trim import trim

        p = params.vector
        tr = trim(params)
        omega = float(tr.x[13])
        s, _, torque, _ = rotor_flow(omega, 0.0, p)
        h = 1e-4
        dmax = p[P_DMAX]
        plus = vane_loads(s, 0.0, 0.0, h * dmax, p)[5]
        minus = vane_loads(s, 0.0, 0.0, -h * dmax, p)[5]
        return RotorModel(float(p[P_JR]), float(p[P_TAU_M]), float(p[P_WMAX]), float(p[P_TMAX]),
                          omega, float(torque), float((plus - minus) / (2.0 * h)))


@functools.lru_cache(maxsize=4)
def default_rotor_model(params_file: str | None = None) -> RotorModel:
    """:meth:`RotorModel.from_params` of a parameter file (default: the paper's), cached."""
    from plant.params import load_params

    return RotorModel.from_params(load_params(params_file))
