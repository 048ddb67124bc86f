"""The events of a scenario, in time order: one schedule that the offline loop (sim/loop.py),
the campaigns and ``hil-plant`` honour identically.

Kinds (:data:`KINDS`):

- ``arm`` (t = 0) and ``takeoff`` (t = :data:`TAKEOFF_AT_S`): a ground start is commanded to
  arm at once and to take off to the scenario's altitude 1 s later, as a pilot does with
  ``hil-fc``. The flight modes refuse the arm (TEMPORARILY_REJECTED) until the pre-arm checks
  pass; the refused command and those after it wait and are asked again at every control step
  (hil-fc and the offline loop alike), so on the estimator the arm and the take-off come in
  the step where the estimator is first ready (about 2.2 s), on truth at 0 s and 1 s;
- ``land``: the scenario's ``control.land_at`` (s);
- ``wind``: a step gust starts or ends. These are *informational*: the gust is part of the wind
  model (plant/wind.py ``StepGust``, read at every physics step by the scalar and batched
  winds), so nothing is applied at a ``wind`` event; the schedule lists it so that a log, a
  plot or a bridge can mark it, and so that a hover start knows where a block of control steps
  may end without changing its result;
- ``fault``: the hook for issue 15's failure injection (PX4's ``SYS_FAILURE_EN`` /
  ``MAV_CMD_INJECT_FAILURE``, a scenario's or ``faults.toml``'s failures). None is read from a
  scenario yet; :meth:`Schedule.with_events` adds them, and the loops stop a compiled block at
  every event, so a fault applied between steps lands at its time.

Times are simulated seconds from the start. :meth:`Schedule.due` gives the events of a
half-open interval ``[t0, t1)``, so stepping ``t0 = k / 250, t1 = (k + 1) / 250`` sees each
event exactly once, at the first control step at or after its time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["KINDS", "TAKEOFF_AT_S", "Event", "Schedule"]

TAKEOFF_AT_S = 1.0  # s after the start: the take-off command of a flight from the ground
KINDS = ("arm", "takeoff", "land", "wind", "fault")
_T_EPS = 1e-9  # s: an event at k / 250 s is due at control step k despite the rounding


@dataclass(frozen=True, slots=True)
class Event:
    """One event: ``t`` (s from the start), ``kind`` (one of :data:`KINDS`), ``data`` (what
    the kind needs: the take-off altitude in m, the wind change's velocity in m/s NED, the
    fault's description) and ``applied``: False when the event is a marker whose effect
    another model already carries (the step gust of the wind model)."""

    t: float
    kind: str
    data: dict[str, Any] = field(default_factory=dict)
    applied: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown event kind {self.kind!r}; known: {', '.join(KINDS)}")
        if not isinstance(self.t, int | float) or not math.isfinite(self.t) or self.t < 0:
            raise ValueError(f"event {self.kind!r} needs a finite time >= 0 s, got {self.t!r}")


class Schedule:
    """The events of one flight, in time order (stable for equal times: arm before take-off).

    Parameters
    ----------
    events : the events (any order)
    """

    def __init__(self, events: Iterable[Event] = ()) -> None:
        self.events: tuple[Event, ...] = tuple(sorted(events, key=lambda e: e.t))

    @classmethod
    def from_scenario(cls, scenario) -> Schedule:
        """The schedule of a :class:`plant.scenario.Scenario`: arm and take-off of a ground
        start, the land command, and the step gusts' start and end (markers)."""
        ev: list[Event] = []
        if scenario.initial_state == "ground":
            ev.append(Event(0.0, "arm"))
            ev.append(Event(TAKEOFF_AT_S, "takeoff", {"altitude_m": float(scenario.altitude)}))
        if scenario.land_at is not None:
            ev.append(Event(float(scenario.land_at), "land"))
        for w in _flat_winds(scenario.wind):
            if w.get("type") != "step":
                continue
            vel = [float(w.get(k, 0.0)) for k in ("north", "east", "down")]
            t0 = float(w["t"])
            ev.append(Event(t0, "wind", {"gust_ned_mps": vel, "what": "step gust starts"},
                            applied=False))
            if w.get("duration") is not None:
                ev.append(Event(t0 + float(w["duration"]), "wind",
                                {"what": "step gust ends"}, applied=False))
        return cls(ev)

    def with_events(self, events: Iterable[Event]) -> Schedule:
        """This schedule with more events (the fault hook)."""
        return Schedule((*self.events, *events))

    def due(self, t0: float, t1: float) -> list[Event]:
        """The events with ``t0 <= t < t1`` (s), in order."""
        return [e for e in self.events if t0 - _T_EPS <= e.t < t1 - _T_EPS]

    def next_time(self, t: float, applied_only: bool = False) -> float:
        """Time (s) of the first event strictly after ``t`` (inf if none)."""
        for e in self.events:
            if e.t > t + _T_EPS and (e.applied or not applied_only):
                return e.t
        return math.inf

    def first(self, kind: str) -> Event | None:
        """The first event of ``kind``, or None."""
        return next((e for e in self.events if e.kind == kind), None)

    def __iter__(self):
        return iter(self.events)

    def __len__(self) -> int:
        return len(self.events)

    def __repr__(self) -> str:
        return "Schedule(" + ", ".join(f"{e.kind}@{e.t:g}s" for e in self.events) + ")"


def _flat_winds(tables) -> list[dict[str, Any]]:
    """The wind tables of a scenario, composites flattened."""
    out: list[dict[str, Any]] = []
    for w in tables or ():
        if w.get("type") == "composite":
            out += _flat_winds(w.get("winds", []))
        else:
            out.append(w)
    return out
