"""The contract between the plant, the flight computer, the closed loop and the bridges, written
once: the sensor readings, the estimate, the target, the actuator command and the actuator
channel table. Every layer reads these; none defines its own. No MAVLink here: ``hil`` maps
them to its messages at the wire (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION,
HIL_ACTUATOR_CONTROLS, SERVO_OUTPUT_RAW).

Units SI; positions NED about the origin (m), velocities NED (m/s), attitude the body-FRD to
NED quaternion (w, x, y, z), body rates FRD (rad/s).

The actuator channel table (:data:`ACTUATORS`) is the one place the saucer's four channels are
named: their index in HIL_ACTUATOR_CONTROLS.controls and in the plant's input vector, their
range, their value when disarmed, and their PWM mapping on SERVO_OUTPUT_RAW. A fifth channel is
one more row here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from plant.readings import GpsReading, ImuReading, TruthSample

__all__ = [
    "ACTUATORS",
    "ACTUATOR_NAMES",
    "N_ACTUATORS",
    "ActuatorCommand",
    "Channel",
    "Estimate",
    "GpsReading",
    "ImuReading",
    "Target",
    "TruthSample",
    "channel",
    "clip_command",
    "from_pwm",
    "to_pwm",
]


@dataclass(frozen=True, slots=True)
class Channel:
    """One actuator channel.

    name: what it drives; index: its place in the command vector, in
    HIL_ACTUATOR_CONTROLS.controls and on SERVO_OUTPUT_RAW (servo ``index + 1``); lo, hi: the
    normalized range; neutral: the value when disarmed or unused; pwm_lo, pwm_hi: the pulse
    width (us) of ``lo`` and ``hi`` on SERVO_OUTPUT_RAW (linear between); description: with
    its sign convention.
    """

    name: str
    index: int
    lo: float
    hi: float
    neutral: float
    pwm_lo: int
    pwm_hi: int
    description: str

    def pwm(self, value: float) -> int:
        """Pulse width (us) of a normalized value (clipped to the range first)."""
        v = min(self.hi, max(self.lo, float(value)))
        return int(round(self.pwm_lo + (self.pwm_hi - self.pwm_lo) * (v - self.lo)
                         / (self.hi - self.lo)))

    def value(self, pwm_us: float) -> float:
        """Normalized value of a pulse width (us); NaN for 0 (no pulse) or out of 500..2500."""
        if not 500.0 <= pwm_us <= 2500.0:
            return float("nan")
        return self.lo + (self.hi - self.lo) * (pwm_us - self.pwm_lo) / (self.pwm_hi - self.pwm_lo)


ACTUATORS: tuple[Channel, ...] = (
    Channel("throttle", 0, 0.0, 1.0, 0.0, 1000, 2000,
            "rotor throttle, 0 stopped .. 1 full"),
    Channel("roll_vane", 1, -1.0, 1.0, 0.0, 1000, 2000,
            "roll vanes, fraction of full deflection; + rolls right (positive body x moment)"),
    Channel("pitch_vane", 2, -1.0, 1.0, 0.0, 1000, 2000,
            "pitch vanes, fraction of full deflection; + pitches nose up (positive body y "
            "moment)"),
    Channel("yaw_vane", 3, -1.0, 1.0, 0.0, 1000, 2000,
            "yaw vanes, fraction of full deflection; + yaws right (positive body z moment)"),
)
N_ACTUATORS = len(ACTUATORS)
ACTUATOR_NAMES = tuple(c.name for c in ACTUATORS)
ACTUATOR_LO = np.array([c.lo for c in ACTUATORS])
ACTUATOR_HI = np.array([c.hi for c in ACTUATORS])
ACTUATOR_NEUTRAL = np.array([c.neutral for c in ACTUATORS])
assert [c.index for c in ACTUATORS] == list(range(N_ACTUATORS))


def channel(name: str) -> Channel:
    """The channel called ``name``. Raises KeyError naming the known ones."""
    for c in ACTUATORS:
        if c.name == name:
            return c
    raise KeyError(f"no actuator channel {name!r}; the channels are {', '.join(ACTUATOR_NAMES)}")


def clip_command(values) -> np.ndarray:
    """A command vector (N_ACTUATORS,) or (N, N_ACTUATORS) clipped to the channels' ranges."""
    return np.clip(np.asarray(values, dtype=float), ACTUATOR_LO, ACTUATOR_HI)


def to_pwm(values) -> list[int]:
    """SERVO_OUTPUT_RAW pulse widths (us) of a command vector, channel by channel."""
    return [c.pwm(v) for c, v in zip(ACTUATORS, values, strict=True)]


def from_pwm(pulses) -> np.ndarray:
    """Normalized command vector of SERVO_OUTPUT_RAW pulse widths (us); NaN where no pulse."""
    return np.array([c.value(p) for c, p in zip(ACTUATORS, pulses, strict=True)])


@dataclass(slots=True)
class Estimate:
    """The vehicle state as the flight computer knows it: time ``t`` (s), ``pos_ned`` (m),
    ``vel_ned`` (m/s), ``quat`` (w, x, y, z), ``rates`` (rad/s). Built at every control step, so
    not frozen (a frozen dataclass takes four times longer to build): do not modify one."""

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


TARGET_MODES = ("idle", "fly", "attitude")


@dataclass(frozen=True, slots=True)
class Target:
    """What the flight computer must make the vehicle do.

    ``mode``: ``"fly"`` (hold ``pos_ned`` and ``yaw``, approaching them within the rate and
    speed limits), ``"attitude"`` (level attitude at ``yaw`` and altitude ``pos_ned[2]``, no
    horizontal position loop: the paper's setting) or ``"idle"`` (on the ground, rotor
    stopped). ``climb_rate_max``, ``descent_rate_max`` (m/s, positive) and ``max_speed`` (m/s,
    horizontal) limit the approach.
    """

    pos_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    climb_rate_max: float = 1.0
    descent_rate_max: float = 0.7
    max_speed: float = 3.0
    mode: str = "fly"


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """One command to the actuators, in :data:`ACTUATORS` order: ``throttle`` 0..1, ``roll``,
    ``pitch``, ``yaw`` vanes -1..1 of full deflection; ``armed``: the motors may spin;
    ``time_usec``: simulated time of the sensor sample it answers (us)."""

    throttle: float
    roll: float
    pitch: float
    yaw: float
    armed: bool = True
    time_usec: int = 0

    def values(self) -> tuple[float, ...]:
        """The channels' values in :data:`ACTUATORS` order (index ``c.index`` is channel
        ``c``)."""
        return (self.throttle, self.roll, self.pitch, self.yaw)

    def as_array(self) -> np.ndarray:
        return np.array(self.values())
