"""The flight computer's parameters: a registry of named values with ranges (PX4's names and
meanings), with no MAVLink. ``hil.autopilot.params`` serves it over MAVLink's parameter
protocol (as REAL32); the offline loop reads the same defaults.

The flight controller's own parameters are registered by :func:`default_registry`; the control
law registers its tunables the same way (``registry.register(Tunable(...), on_change=...)``).
A value is checked before it is taken: out of range or not finite is refused with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

__all__ = ["MAX_ID_LEN", "ParamRegistry", "Tunable", "default_registry"]

MAX_ID_LEN = 16


@dataclass(frozen=True, slots=True)
class Tunable:
    """A REAL32 parameter: name (at most 16 characters), default, inclusive range, description
    with units."""

    name: str
    default: float
    minimum: float
    maximum: float
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > MAX_ID_LEN or not self.name.isascii():
            raise ValueError(f"parameter name {self.name!r} must be 1..16 ASCII characters")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"{self.name}: default {self.default} outside range")


class ParamRegistry:
    """Named REAL32 values with ranges; ``set`` checks before taking a value."""

    def __init__(self) -> None:
        self._params: dict[str, Tunable] = {}
        self._values: dict[str, float] = {}
        self._callbacks: dict[str, Callable[[str, float], None]] = {}

    def register(
        self, tunable: Tunable, on_change: Callable[[str, float], None] | None = None
    ) -> None:
        """Add a parameter (its value starts at the default); ``on_change(name, value)`` is called
        after each accepted change.

        Raises
        ------
        ValueError
            If the name is already registered.
        """
        if tunable.name in self._params:
            raise ValueError(f"parameter {tunable.name} already registered")
        self._params[tunable.name] = tunable
        self._values[tunable.name] = float(tunable.default)
        if on_change is not None:
            self._callbacks[tunable.name] = on_change

    def register_all(
        self, tunables: Iterable[Tunable], on_change: Callable[[str, float], None] | None = None
    ) -> None:
        """Register several parameters with the same callback."""
        for t in tunables:
            self.register(t, on_change)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def __len__(self) -> int:
        return len(self._params)

    def names(self) -> list[str]:
        """Names in registration order (their PARAM_VALUE index)."""
        return list(self._params)

    def get(self, name: str) -> float:
        """Current value. Raises KeyError for an unknown name."""
        return self._values[name]

    def spec(self, name: str) -> Tunable:
        """The registered Tunable. Raises KeyError for an unknown name."""
        return self._params[name]

    def index(self, name: str) -> int:
        """PARAM_VALUE index of a name."""
        return self.names().index(name)

    def check(self, name: str, value: float) -> str | None:
        """Reason why ``value`` cannot be taken for ``name``, or None."""
        spec = self._params.get(name)
        if spec is None:
            return f"unknown parameter {name}"
        if not math.isfinite(value):
            return f"{name}: value {value} not finite"
        if not spec.minimum <= value <= spec.maximum:
            return f"{name}: {value:g} outside [{spec.minimum:g}, {spec.maximum:g}]"
        return None

    def set(self, name: str, value: float) -> str | None:
        """Take ``value`` if valid; returns None on success, else the refusal reason."""
        reason = self.check(name, value)
        if reason is not None:
            return reason
        self._values[name] = float(value)
        callback = self._callbacks.get(name)
        if callback is not None:
            callback(name, float(value))
        return None


def default_registry() -> ParamRegistry:
    """The flight controller's own parameters: PX4's names, with PX4's meanings, types (all
    REAL32 here) and ranges, narrower where the saucer needs it (tests/test_px4_commands.py
    holds them against PX4's definitions). Deviations: COM_DL_LOSS_T is INT32 in PX4 (5-300 s)
    and REAL32 from 1 s here (the tests cut links for a second); COM_DLL_HOLD_T is the
    saucer's (PX4 chooses the action with NAV_DLL_ACT); NAV_ACC_RAD defaults to 1.5 m (PX4:
    10 m), the saucer's missions being small. RTL_RETURN_ALT has PX4's default (60 m) and
    minimum (0 m); PX4 gives it no maximum and the registry needs one: 1000 m, the highest hold
    point of the state machine. COM_OF_LOSS_T is PX4's (REAL32, 1 s, 0-60 s); COM_OBL_RC_ACT is
    INT32 in PX4 (values -1..7 or 0..7 by version) and REAL32 0-5 here: Terminate (6) and Disarm
    (7) are not offered."""
    reg = ParamRegistry()
    reg.register_all(
        [
            Tunable("MIS_TAKEOFF_ALT", 2.5, 0.5, 50.0,
                    "take-off altitude above the vehicle, and the minimum of a take-off (m)"),
            Tunable("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "ground link silence before failsafe (s)"),
            Tunable(
                "COM_DLL_HOLD_T", 5.0, 0.0, 300.0,
                "saucer: hold time after link loss before landing (s)",
            ),
            Tunable("COM_DISARM_LAND", 2.0, -1.0, 20.0,
                    "auto-disarm delay after touchdown (s), negative: never"),
            Tunable("COM_DISARM_PRFLT", 10.0, -1.0, 300.0,
                    "auto-disarm if no take-off (s), zero or negative: never"),
            Tunable("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "take-off climb rate (m/s)"),
            Tunable("MPC_LAND_SPEED", 0.7, 0.6, 3.0, "landing descent rate (m/s)"),
            Tunable("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "climb rate in autonomous modes (m/s)"),
            Tunable("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "descent rate in autonomous modes (m/s)"),
            Tunable("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "absolute maximum climb rate (m/s)"),
            Tunable("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "absolute maximum descent rate (m/s)"),
            Tunable("NAV_ACC_RAD", 1.5, 0.05, 200.0,
                    "acceptance radius of a mission item that gives none (m)"),
            Tunable("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0,
                    "vertical acceptance radius of mission items (m)"),
            Tunable("RTL_RETURN_ALT", 60.0, 0.0, 1000.0,
                    "return altitude above home; the vehicle climbs to it unless higher (m)"),
            Tunable("MPC_VEL_MANUAL", 10.0, 3.0, 20.0, "Position mode: full-stick speed (m/s)"),
            Tunable("MPC_HOLD_DZ", 0.1, 0.0, 1.0, "stick deadzone of POSCTL/ALTCTL (0..1)"),
            Tunable("MPC_HOLD_MAX_XY", 0.8, 0.0, 3.0,
                    "Position mode: speed below which a centred stick locks the point (m/s)"),
            Tunable("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "full-stick yaw rate (deg/s)"),
            Tunable("COM_RC_LOSS_T", 0.5, 0.0, 35.0,
                    "MANUAL_CONTROL silence before manual control is lost (s)"),
            Tunable("COM_FAIL_ACT_T", 5.0, 0.0, 25.0,
                    "hold before a failsafe action (manual-control loss: Return) (s)"),
            Tunable("COM_OF_LOSS_T", 1.0, 0.0, 60.0,
                    "offboard setpoint silence before the offboard-loss failsafe (s)"),
            Tunable("COM_OBL_RC_ACT", 0.0, 0.0, 5.0,
                    "offboard-loss action: 0 position, 1 altitude, 2 manual, 5 hold (all hold "
                    "here), 3 return, 4 land"),
        ]
    )  # fmt: skip
    return reg
