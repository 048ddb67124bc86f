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

LNDMC_Z_VEL_MAX = 0.25  # m/s, PX4's default
LNDMC_XY_VEL_MAX = 1.5  # m/s, PX4's default
LNDMC_ROT_MAX_DEG = 20.0  # deg/s, PX4's default
LNDMC_TRIG_TIME = 1.0  # s, PX4's default: the three stages take a third each
LAND_ALT_MAX_M = 0.5  # m above home: close to the ground
WIDEN = 2.5  # thresholds once the stage is reached (PX4)

FLYING, GROUND_CONTACT, MAYBE_LANDED, LANDED = 0, 1, 2, 3
STAGE_NAMES = ("flying", "ground contact", "maybe landed", "landed")


class LandDetector:
    """The three-stage land detector; :meth:`update` at every control step.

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
        self.reset()

    def reset(self) -> None:
        """Flying, no stage pending (at take-off)."""
        self.stage = FLYING
        self._since: float | None = None  # when the next stage's criteria began to hold
        self.stage_time: float | None = None  # when the current stage was reached

    @property
    def ground_contact(self) -> bool:
        return self.stage >= GROUND_CONTACT

    def update(self, t: float, pos_ned, vel_ned, rates, throttle: float,
               descending: bool) -> int:
        """Advance to time ``t`` (s) with the estimate (``pos_ned`` m about home, ``vel_ned``
        m/s, body ``rates`` rad/s), the last throttle command (0..1) and whether a descent is
        commanded; returns the stage (:data:`FLYING` ... :data:`LANDED`)."""
        stage = self.stage
        widen = WIDEN if stage >= MAYBE_LANDED else 1.0
        vz = abs(float(vel_ned[2]))
        vxy = math.hypot(float(vel_ned[0]), float(vel_ned[1]))
        contact = (descending and -float(pos_ned[2]) < LAND_ALT_MAX_M
                   and vz <= LNDMC_Z_VEL_MAX * widen and vxy <= LNDMC_XY_VEL_MAX
                   and throttle < self.hover_throttle)
        rot = math.hypot(float(rates[0]), float(rates[1]))
        quiet = (throttle <= 0.1 * self.hover_throttle
                 and rot <= math.radians(LNDMC_ROT_MAX_DEG) * widen)
        holds = (contact, contact and quiet, contact and quiet)
        # drop at once to the highest stage whose criteria still hold
        while stage > FLYING and not holds[stage - 1]:
            stage -= 1
            self._since = None
        if stage < self.stage:
            self.stage, self.stage_time = stage, t
        if stage < LANDED and holds[stage]:
            if self._since is None:
                self._since = t
            if t - self._since >= self.trigger_time / 3.0 - 1e-9:
                self.stage, self.stage_time, self._since = stage + 1, t, None
        else:
            self._since = None
        return self.stage
