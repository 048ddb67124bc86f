"""MAVLink's parameter protocol over the flight computer's registry (controller/params.py).

A value is checked before it is taken: out of range, not finite, or of another type than REAL32
is refused, the old value is echoed in PARAM_VALUE and a STATUSTEXT says why.
"""

from __future__ import annotations

import logging

from controller.params import ParamRegistry, Tunable, default_registry
from hil.wire import mavlink2

__all__ = ["ParamRegistry", "ParamProtocol", "Tunable", "default_registry"]

log = logging.getLogger(__name__)

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


def _decode_id(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw)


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
        """PARAM_VALUE of one parameter."""
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"),
            self.registry.get(name),
            REAL32,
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
            name = _decode_id(msg.param_id)
            if name not in self.registry:
                return [], f"unknown parameter {name}"
            if msg.param_type != REAL32:
                return [self.param_value(name)], (
                    f"{name}: type {msg.param_type} refused, REAL32 expected"
                )
            old = self.registry.get(name)
            reason = self.registry.set(name, float(msg.param_value))
            if reason is not None:
                return [self.param_value(name)], f"refused: {reason}"
            log.info("param %s: %g -> %g", name, old, self.registry.get(name))
            return [self.param_value(name)], None
        return [], None
