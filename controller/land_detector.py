"""Touchdown detection as PX4's multicopter land detector does it, in three stages.

- *ground contact*: a descent is commanded, the vehicle is close to the ground, it no longer
  moves vertically (``|v_z| <= LNDMC_Z_VEL_MAX``) nor horizontally (``|v_xy| <=
  LNDMC_XY_VEL_MAX``) and its thrust is low, for ``LNDMC_TRIG_TIME / 3``. The law then stops
  the horizontal loops (level attitude setpoint, as PX4's position controller turns its
  horizontal thrust off) and cuts the throttle.
- *maybe landed*: ground contact, and the throttle at most a tenth of hover and no rotation
  (``|omega_xy| <= LNDMC_ROT_MAX``), for ``LNDMC_TRIG_TIME / 3`` more.
- *landed*: maybe landed for ``LNDMC_TRIG_TIME / 3`` more.

Once in a stage its speed and rotation thresholds widen 2.5 times (PX4: the estimate of a
vehicle on the ground is disturbed by the rotor spinning down); a criterion that fails drops the
stage at once. The saucer's deviations: its "low thrust" is below the hover throttle (PX4: 30 %
of the way from MPC_THR_MIN to hover), because the saucer's altitude loop, stopped by the
ground while it descends at MPC_LAND_SPEED, asks for about 0.9 times the hover throttle, not
for idle; and "close to the ground" is the height above home (``LAND_ALT_MAX_M``), as there is
no distance sensor.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LNDMC_Z_VEL_MAX = 0.25  # m/s, PX4's default
LNDMC_XY_VEL_MAX = 1.5  # m/s, PX4's default
LNDMC_ROT_MAX_DEG = 20.0  # deg/s, PX4's default
LNDMC_TRIG_TIME = 1.0  # s, PX4's default: the three stages take a third each
LAND_ALT_MAX_M = 0.5  # m above home: close to the ground
WIDEN = 2.5  # thresholds once the stage is reached (PX4)
_ROT_MAX = math.radians(LNDMC_ROT_MAX_DEG)  # rad/s

FLYING, GROUND_CONTACT, MAYBE_LANDED, LANDED = 0, 1, 2, 3
STAGE_NAMES = ("flying", "ground contact", "maybe landed", "landed")

# The detector's state: three floats at an offset ``o`` of a state vector (the flight
# computer's, controller/flight_computer.py, or a LandDetector's own): the stage, when the next
# stage's criteria began to hold (NaN: not holding) and when the current stage was reached
# (NaN: never since the reset).
LD_STAGE, LD_SINCE, LD_STAGE_T = 0, 1, 2
N_LAND_STATE = 3


@njit(cache=True, error_model="numpy")
def land_reset(st, o):
    """Flying, no stage pending (at take-off): the state at ``st[o:o + 3]``."""
    st[o + LD_STAGE] = 0.0
    st[o + LD_SINCE] = np.nan
    st[o + LD_STAGE_T] = np.nan


@njit(cache=True, error_model="numpy")
def land_update(st, o, t, pos, vel, rates, throttle, descending, hover_throttle,
                trigger_time):
    """Advance the detector (state ``st[o:o + 3]``) to time ``t`` (s) with the estimate
    (``pos`` m about home, ``vel`` m/s NED, body ``rates`` rad/s), the last throttle command
    (0..1) and whether a descent is commanded; returns the stage (:data:`FLYING` ...
    :data:`LANDED`). The one implementation, compiled, behind :class:`LandDetector` and the
    flight computer's step."""
    stage = int(st[o + LD_STAGE])
    prev = stage
    widen = WIDEN if stage >= MAYBE_LANDED else 1.0
    vz = abs(vel[2])
    vxy = math.hypot(vel[0], vel[1])
    contact = (descending and -pos[2] < LAND_ALT_MAX_M
               and vz <= LNDMC_Z_VEL_MAX * widen and vxy <= LNDMC_XY_VEL_MAX
               and throttle < hover_throttle)
    rot = math.hypot(rates[0], rates[1])
    quiet = throttle <= 0.1 * hover_throttle and rot <= _ROT_MAX * widen
    # drop at once to the highest stage whose criteria still hold
    while stage > FLYING and not (contact if stage == GROUND_CONTACT else (contact and quiet)):
        stage -= 1
        st[o + LD_SINCE] = np.nan
    if stage < prev:
        st[o + LD_STAGE] = stage
        st[o + LD_STAGE_T] = t
    hold_next = contact if stage == FLYING else (contact and quiet)
    if stage < LANDED and hold_next:
        if math.isnan(st[o + LD_SINCE]):
            st[o + LD_SINCE] = t
        if t - st[o + LD_SINCE] >= trigger_time / 3.0 - 1e-9:
            st[o + LD_STAGE] = stage + 1
            st[o + LD_STAGE_T] = t
            st[o + LD_SINCE] = np.nan
    else:
        st[o + LD_SINCE] = np.nan
    return int(st[o + LD_STAGE])


class LandDetector:
    """The three-stage land detector on its own (the flight computer runs the same compiled
    :func:`land_update` on its own state); :meth:`update` at every control step.

    Parameters
    ----------
    hover_throttle : throttle (0..1) of the hover trim
    trigger_time : LNDMC_TRIG_TIME (s)
    """

    def __init__(self, hover_throttle: float, trigger_time: float = LNDMC_TRIG_TIME) -> None:
        if not 0.0 < hover_throttle < 1.0:
            raise ValueError(f"hover throttle must be in (0, 1), got {hover_throttle}")
        if not trigger_time > 0.0:
            raise ValueError(f"trigger time must be positive, got {trigger_time}")
        self.hover_throttle = float(hover_throttle)
        self.trigger_time = float(trigger_time)
        self._st = np.zeros(N_LAND_STATE)
        self.reset()

    def reset(self) -> None:
        """Flying, no stage pending (at take-off)."""
        land_reset(self._st, 0)

    @property
    def stage(self) -> int:
        """The stage reached (:data:`FLYING` ... :data:`LANDED`)."""
        return int(self._st[LD_STAGE])

    @property
    def stage_time(self) -> float | None:
        """When the current stage was reached (s), None if never since the reset."""
        t = float(self._st[LD_STAGE_T])
        return None if math.isnan(t) else t

    @property
    def ground_contact(self) -> bool:
        return self.stage >= GROUND_CONTACT

    def update(self, t: float, pos_ned, vel_ned, rates, throttle: float,
               descending: bool) -> int:
        """Advance to time ``t`` (s) with the estimate (``pos_ned`` m about home, ``vel_ned``
        m/s, body ``rates`` rad/s), the last throttle command (0..1) and whether a descent is
        commanded; returns the stage (:data:`FLYING` ... :data:`LANDED`)."""
        f = np.ascontiguousarray
        return land_update(self._st, 0, float(t), f(pos_ned, float), f(vel_ned, float),
                           f(rates, float), float(throttle), bool(descending),
                           self.hover_throttle, self.trigger_time)
