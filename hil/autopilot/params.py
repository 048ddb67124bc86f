"""MAVLink's parameter protocol over the flight computer's registry (controller/params.py).

Types as PX4 sends them (src/modules/mavlink/mavlink_parameters.cpp): a REAL32 parameter is
PARAM_VALUE type MAV_PARAM_TYPE_REAL32 with its value in ``param_value``; an INT32 is type
MAV_PARAM_TYPE_INT32 with the int32's four bytes copied into the float field (the "bytewise"
encoding, which MAVSDK and MAVProxy decode for an autopilot that says MAV_AUTOPILOT_PX4;
ArduPilot instead casts the integer to a float). PARAM_SET is read the same way.

A value is checked before it is taken: a PARAM_SET whose type is not the parameter's (an INT32
set as REAL32 or the reverse; PX4 ignores those), out of range, not finite, not an integer or
not one of an enumeration's values is refused, the value in force is echoed in PARAM_VALUE and
a STATUSTEXT says why. (PX4 stores any value of the right type: its ranges are metadata for the
ground station's editor. Refusing keeps the flight computer within the values it was built and
tested for; the echo tells a station such as MAVSDK at once that the write did not take.)
"""

from __future__ import annotations

import logging
import struct

from controller.params import INT32, REAL32, ParamRegistry, Tunable, default_registry
from hil.wire import mavlink2

__all__ = [
    "MAV_TYPES",
    "ParamProtocol",
    "ParamRegistry",
    "Tunable",
    "decode_value",
    "default_registry",
    "encode_value",
]

log = logging.getLogger(__name__)

MAV_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
MAV_INT32 = mavlink2.MAV_PARAM_TYPE_INT32
MAV_TYPES = {REAL32: MAV_REAL32, INT32: MAV_INT32}  # registry type -> MAV_PARAM_TYPE
_NAMES = {MAV_REAL32: "REAL32", MAV_INT32: "INT32"}

_INT32 = struct.Struct("<i")
_FLOAT = struct.Struct("<f")


def encode_value(kind: str, value: float) -> float:
    """The float that carries ``value`` in PARAM_VALUE / PARAM_SET's ``param_value``: the value
    for a REAL32, the int32's little-endian bytes read as a float32 for an INT32."""
    if kind == INT32:
        return _FLOAT.unpack(_INT32.pack(int(value)))[0]
    return float(value)


def decode_value(mav_type: int, raw: float) -> float:
    """The value a ``param_value`` field of type ``mav_type`` carries (INT32: its bytes).

    A float field holding a signalling NaN may come out of the float32 -> float64 -> float32
    round trip quieted; those bit patterns are the int32 values above 2**31 - 2**23 and those
    between -2**23 and -2**22, far outside every INT32 parameter's range: refused either way.
    """
    if mav_type == MAV_INT32:
        return float(_INT32.unpack(_FLOAT.pack(raw))[0])
    return float(raw)


def _decode_id(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw)


def _type_name(mav_type: int) -> str:
    return f"{mav_type} ({_NAMES[mav_type]})" if mav_type in _NAMES else str(mav_type)


class ParamProtocol:
    """PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET over a registry.

    ``handle(msg)`` returns the PARAM_VALUEs to send back on the link the request came from and
    the reason of a refusal (None if none), which the caller reports (STATUSTEXT, log; the
    autopilot limits their rate). A refused PARAM_SET echoes the value in force; an unknown
    parameter gets no PARAM_VALUE (it would name a parameter that does not exist).
    """

    def __init__(self, registry: ParamRegistry) -> None:
        self.registry = registry

    def param_value(self, name: str) -> mavlink2.MAVLink_param_value_message:
        """PARAM_VALUE of one parameter, in its type and PX4's encoding."""
        kind = self.registry.spec(name).kind
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"),
            encode_value(kind, self.registry.get(name)),
            MAV_TYPES[kind],
            len(self.registry),
            self.registry.index(name),
        )

    def handle(self, msg: object) -> tuple[list[object], str | None]:
        """Answer one parameter message: (PARAM_VALUEs, refusal reason or None); other
        messages give ([], None)."""
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.param_value(n) for n in self.registry.names()], None
        if kind == "PARAM_REQUEST_READ":
            name = _decode_id(msg.param_id)
            if msg.param_index >= 0:
                names = self.registry.names()
                if msg.param_index >= len(names):
                    return [], f"param index {msg.param_index} out of range"
                name = names[msg.param_index]
            if name not in self.registry:
                return [], f"unknown parameter {name}"
            return [self.param_value(name)], None
        if kind == "PARAM_SET":
            return self._set(msg)
        return [], None

    def _set(self, msg: object) -> tuple[list[object], str | None]:
        name = _decode_id(msg.param_id)
        if name not in self.registry:
            return [], f"unknown parameter {name}"
        spec = self.registry.spec(name)
        expected = MAV_TYPES[spec.kind]
        if msg.param_type != expected:
            return [self.param_value(name)], (
                f"{name}: type {_type_name(msg.param_type)} refused, {spec.kind} expected"
            )
        old = self.registry.get(name)
        reason = self.registry.set(name, decode_value(expected, msg.param_value))
        if reason is not None:
            return [self.param_value(name)], f"refused: {reason}"
        log.info("param %s: %g -> %g", name, old, self.registry.get(name))
        return [self.param_value(name)], None
