"""``hil-fc``: the flight-control computer, connected to the plant like PX4 is.

The plant is the simulator server (``--sim``, default ``tcp:127.0.0.1:4560``; or ``udpin:``, or a
serial device with ``--baud``). Each HIL_SENSOR (250 Hz) is one control step in lockstep: the
estimate is updated, the flight state machine advances, the control law runs against the
state machine's target, and HIL_ACTUATOR_CONTROLS goes back at once with the armed and lockstep
flags and the sensor's ``time_usec``. HIL_GPS feeds the estimator and GPS_RAW_INT;
HIL_STATE_QUATERNION is the estimate with ``--truth``. Towards ground stations (``--gcs``,
repeatable) the :class:`hil.autopilot.autopilot.Autopilot` speaks PX4's dialect of MAVLink.

Simulator watchdog, with PX4's timeouts: HIL_SENSOR silent for ``SIM_STALL_S`` (wall clock)
clears the sensor health bits (SYS_STATUS sent at once); silent for ``SIM_LOSS_S``, PX4's sensor
timeout (its sensors module's ``SENSOR_TIMEOUT``, 300 ms), means the plant died or stalled: the
flight controller, which only ever answers sensor samples, has stopped commanding, and says so
(STATUSTEXT CRITICAL "simulator lost") and reports the recovery when samples return (NOTICE).
A shorter stall that recovered is a WARNING ("simulator stalled"), at most one every
``STALL_TEXT_INTERVAL_S`` with the count of the others. A 1 Hz HEARTBEAT goes to the plant, so
that a UDP simulator (``udpin:``) learns where to send. Ground links: ``--signing-key`` (MAVLink 2
signing), ``--gcs-sysid`` (allow-list), ``--bind`` (listeners beyond loopback), see
``docs/safety.md``.

Interfaces expected from the controller package (duck-typed, so ``controller`` never imports
``hil``):

* control law, loaded by ``--law MODULE:CALLABLE`` (default ``controller.loader:make_law``): the
  callable takes no argument and returns an object with
  ``update(t_s, estimate, target) -> (throttle 0..1, roll, pitch, yaw vanes -1..1)``, where
  ``estimate`` has ``pos_ned``, ``vel_ned`` (m, m/s, NED about the origin), ``quat`` (w, x, y,
  z body-to-NED), ``rates`` (rad/s, FRD) and ``target`` has ``pos_ned`` (hold point, m), ``yaw``
  (rad), ``climb_rate_max``, ``descent_rate_max`` (m/s, positive). Optional: ``reset()`` (called
  at each take-off), ``tunables() -> iterable of hil.autopilot.params.Tunable`` and
  ``set_param(name, value)`` (its tunables are then served as MAVLink parameters).
* estimator, ``--estimator MODULE:CALLABLE`` (default ``controller.estimator:make_estimator``):
  an object with ``update_imu(ImuReading)``, ``update_gps(GpsReading, pos_ned)`` (the fix and
  its NED position about the origin, m) and ``estimate() -> estimate or None`` (None until
  converged); optional ``healthy() -> bool``. Until it exists, ground truth is used (logged).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from controller.modes import FlightState, Target, Transition
from hil.autopilot.params import ParamRegistry, Tunable, default_registry
from hil.cli_args import (
    Parser,
    factory_spec,
    fail,
    input_file_problem,
    positive_float,
    positive_int,
    readable_file,
    sysid,
)
from hil.link import Link, LinkError, listen_url, read_signing_key
from hil.realtime import add_priority_argument, apply_priority, lockstep_spin_s, settle
from hil.startup import BootingAutopilot, KernelLoader, announce_compile
from hil.wire import (
    HIL_ACTUATOR_CONTROLS,
    ActuatorCommand,
    hil_actuator_controls_fields,
    hil_gps_to_gps,
    hil_sensor_to_imu,
    hil_state_to_truth,
    mavlink2,
)
from plant.readings import GpsReading, ImuReading, TruthSample

if TYPE_CHECKING:
    from hil.autopilot.autopilot import Autopilot

__all__ = [
    "ControlLaw",
    "Estimator",
    "FlightController",
    "LawAdapter",
    "TruthEstimator",
    "load_factory",
    "main",
]

log = logging.getLogger("hil.fc")

DEFAULT_SIM_URL = "tcp:127.0.0.1:4560"
DEFAULT_LAW = "controller.loader:make_law"
DEFAULT_ESTIMATOR = "controller.estimator:make_estimator"
SIM_RESTART_S = 0.5  # sim time going back more than this (or at all after a reconnection): restart
TRUTH_MAX_AGE_S = 0.1  # truth older than this (sim time) makes the truth estimator unhealthy
TRUTH_WAIT_S = 0.002  # --truth: how long a sample waits for the truth sent right behind it
SIM_STALL_S = 0.08  # HIL_SENSOR silence (wall clock) after which the sensors are unhealthy
SIM_LOSS_S = 0.3  # ... and the simulator lost (PX4's SENSOR_TIMEOUT: a sensor fails after it)
STALL_TEXT_INTERVAL_S = 10.0  # at most one "simulator stalled" WARNING per this (s, wall)
MAX_RANGE_M = (100_000.0, 10_000.0)  # a fix or truth farther from the origin (horizontal,
# vertical, m) is refused: it would be a teleport, and a home there would be out of range
SIM_HEARTBEAT_S = 1.0
DEFAULT_GCS_URLS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")  # the autopilot's
RACING_GAP_S = 0.0015  # samples closer than this (wall): the plant runs lockstep faster than
# real time (in real time they come every 4 ms): then busy-poll for the next one
_NO_OUTPUT = (0.0, 0.0, 0.0, 0.0)
_MAX_HORIZONTAL_M, _MAX_VERTICAL_M = MAX_RANGE_M
_isfinite = math.isfinite
_ERROR_KEYS = tuple((f"max_{k}", f"sumsq_{k}") for k in ("attitude_deg", "position_m",
                                                          "velocity_mps"))


def load_flight_stack() -> None:
    """Import the autopilot and the geodesy, whose modules import numba (and compile it on a
    cold cache): ``hil-fc`` opens its links before this runs (:mod:`hil.startup`), everything
    here that uses them calls it first. Cheap once done."""
    global Autopilot, Estimate, Home, geodetic_to_ned, tm  # noqa: PLW0603
    if "tm" in globals():
        return
    from hil.autopilot import telemetry as tm
    from hil.autopilot.autopilot import Autopilot, Estimate
    from plant.geodesy import Home, geodetic_to_ned


class ControlLaw(Protocol):
    """What ``hil-fc`` expects of the control law (see the module docstring)."""

    def update(
        self, t_s: float, estimate: Any, target: Target
    ) -> tuple[float, float, float, float]: ...


class Estimator(Protocol):
    """What ``hil-fc`` expects of the state estimator (see the module docstring)."""

    def update_imu(self, imu: ImuReading) -> None: ...

    def update_gps(self, gps: GpsReading, pos_ned: np.ndarray) -> None: ...

    def estimate(self) -> Any: ...


class TruthEstimator:
    """Ground truth (HIL_STATE_QUATERNION) as the estimate: ``--truth``, and the stand-in until
    the controller package provides an estimator."""

    def __init__(self) -> None:
        load_flight_stack()
        self._truth: TruthSample | None = None
        self._imu_time = -math.inf

    def update_truth(self, truth: TruthSample) -> None:
        self._truth = truth

    def update_imu(self, imu: ImuReading) -> None:
        self._imu_time = imu.time_s

    def update_gps(self, gps: GpsReading, pos_ned: np.ndarray) -> None:
        pass

    def healthy(self) -> bool:
        t = self._truth
        return t is not None and self._imu_time - t.time_s <= TRUTH_MAX_AGE_S

    def estimate(self) -> Estimate | None:
        t = self._truth
        if t is None:
            return None
        return Estimate(t.time_s, t.pos_ned, t.vel_ned, t.quat, t.rates)


def _as_estimate(raw: Any) -> Estimate | None:
    """A checked Estimate from whatever the estimator returned (None if unusable)."""
    if raw is None:
        return None
    isfinite = _isfinite
    if isinstance(raw, Estimate):  # ours (truth): only the checks, when its fields are arrays
        try:
            values = (raw.pos_ned.tolist() + raw.vel_ned.tolist() + raw.quat.tolist()
                      + raw.rates.tolist())
            # a finite sum has finite terms; only a non-finite one needs each term looked at
            good = ((isfinite(sum(values)) or all(map(isfinite, values)))
                    and len(raw.quat) == 4)
        except (AttributeError, TypeError):  # not 1-D arrays of numbers: checked as others
            pass
        else:
            return raw if good else None
    try:
        c = np.ascontiguousarray  # float64, C order: what the control law is compiled for
        pos = c(raw.pos_ned, dtype=float).reshape(3)
        vel = c(raw.vel_ned, dtype=float).reshape(3)
        quat = c(raw.quat, dtype=float).reshape(4)
        rates = c(raw.rates, dtype=float).reshape(3)
        t = getattr(raw, "time_s", None)  # controller.law.Estimate calls it t
        e = Estimate(float(getattr(raw, "t", math.nan) if t is None else t), pos, vel, quat, rates)
    except (AttributeError, TypeError, ValueError):
        return None
    w, x, y, z = q = quat.tolist()
    values = pos.tolist() + vel.tolist() + q + rates.tolist()
    if not (isfinite(sum(values)) or all(map(isfinite, values))):
        return None
    if abs(math.sqrt(w * w + x * x + y * y + z * z) - 1.0) > 0.1:
        return None
    return e


def _positional_arity(fn: Any) -> int:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return 3
    kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return sum(1 for p in sig.parameters.values() if p.kind in kinds)


class LawAdapter:
    """Runs the control law safely: outputs clipped to the actuator ranges, a non-finite output
    or an exception replaced by the last good output; all counted.

    Two call styles are accepted: ``update(t_s, estimate, target) -> 4 numbers`` (the contract
    above), and ``update(estimate, target) -> Command`` of ``controller.law.FlightControlLaw``
    (its own Estimate and Target types are then built here, its Command read by attribute).
    """

    def __init__(self, law: Any, params: ParamRegistry | None = None) -> None:
        self.law = law
        self._controller_style = _positional_arity(law.update) == 2
        self._update = self._update_controller_style if self._controller_style else law.update
        self.last = (0.0, 0.0, 0.0, 0.0)
        self.attitude_setpoint: tuple[float, float, float] | None = None  # if the law says
        self.counts = {"steps": 0, "saturated": 0, "non_finite": 0, "errors": 0}
        tunables: Iterable[Tunable] = ()
        if hasattr(law, "tunables") and params is not None:
            tunables = list(law.tunables())
            setter = getattr(law, "set_param", None)
            params.register_all(tunables, on_change=setter)
            for t in tunables:  # the registry's defaults are the law's starting values
                if setter is not None:
                    setter(t.name, params.get(t.name))

    def current_attitude_setpoint(self) -> tuple[float, float, float] | None:
        """The law's latest roll, pitch, yaw setpoint (rad), None before its first step: the
        one its last Command carried, else the last ``attitude_setpoint`` of the inner law's
        ``last`` (``controller.law.TupleLawAdapter``, whose steps return plain tuples). Read
        at the ATTITUDE_TARGET rate, not at every control step."""
        if self.attitude_setpoint is not None:
            return self.attitude_setpoint
        sp = getattr(getattr(self.law, "last", None), "attitude_setpoint", None)
        if sp is None or len(sp) != 3 or not all(math.isfinite(v) for v in sp):
            return None
        return (float(sp[0]), float(sp[1]), float(sp[2]))

    def reset(self) -> None:
        """Reset the law's internal state (called at each take-off)."""
        self.last = (0.0, 0.0, 0.0, 0.0)
        reset = getattr(self.law, "reset", None)
        if reset is not None:
            reset()

    def step(self, t_s: float, estimate: Estimate, target: Target) -> tuple[float, ...]:
        """One control step: (throttle 0..1, roll, pitch, yaw -1..1)."""
        counts = self.counts
        counts["steps"] += 1
        try:
            raw = self._update(t_s, estimate, target)
            if type(raw) is not tuple and hasattr(raw, "throttle"):
                sp = getattr(raw, "attitude_setpoint", None)
                if sp is not None and len(sp) == 3 and all(math.isfinite(v) for v in sp):
                    self.attitude_setpoint = tuple(float(v) for v in sp)
                raw = (raw.throttle, raw.roll, raw.pitch, raw.yaw)
            out = tuple(map(float, raw))
        except Exception:  # noqa: BLE001 - the law must not take the flight controller down
            counts["errors"] += 1
            if counts["errors"] in (1, 10, 100):
                log.exception("control law failed (%d times)", counts["errors"])
            return self.last
        if len(out) != 4:
            counts["non_finite"] += 1
            return self.last
        # min(hi, max(lo, v)), written out; never NaN or infinite, so an output equal to its
        # clipped value is finite and in range, and only a different one needs a closer look
        thr, roll, pitch, yaw = out
        clipped = (
            1.0 if thr >= 1.0 else (thr if thr > 0.0 else 0.0),
            1.0 if roll >= 1.0 else (roll if roll > -1.0 else -1.0),
            1.0 if pitch >= 1.0 else (pitch if pitch > -1.0 else -1.0),
            1.0 if yaw >= 1.0 else (yaw if yaw > -1.0 else -1.0),
        )
        if clipped != out:
            if not all(map(_isfinite, out)):
                counts["non_finite"] += 1
                return self.last
            counts["saturated"] += 1
        self.last = clipped
        return clipped

    def _update_controller_style(self, t_s: float, estimate: Estimate, target: Target) -> Any:
        from controller import law as claw

        est = claw.Estimate(t_s, estimate.pos_ned, estimate.vel_ned, estimate.quat, estimate.rates)
        tgt = claw.Target(
            pos_ned=np.asarray(target.pos_ned, dtype=float),
            yaw=target.yaw,
            mode="fly",
            max_climb=target.climb_rate_max,
            max_descent=target.descent_rate_max,
        )
        return self.law.update(est, tgt)


def load_factory(spec: str) -> Any:
    """Import ``MODULE:CALLABLE`` and return the callable.

    Raises
    ------
    ImportError
        If the module or the attribute does not exist.
    """
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ImportError(f"{spec!r}: expected MODULE:CALLABLE")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attr)
    except AttributeError as exc:
        raise ImportError(f"{module_name} has no {attr}") from exc


class FlightController:
    """The ``hil-fc`` loop: simulator link, estimator, law, autopilot.

    Parameters
    ----------
    law : object
        Control law (see the module docstring).
    sim_url : str
        Simulator link (pymavlink connection string).
    gcs_urls : sequence of str or Link
        Ground-station links (strings, or links open as the autopilot opens them).
    estimator : object, optional
        State estimator; None uses ground truth (:class:`TruthEstimator`).
    baud : int
        Serial baud rate of the simulator link.
    log_interval_s : float
        Period of the counter log lines (s, wall clock).
    signing_key : bytes, optional
        MAVLink 2 signing key of the ground links (32 bytes).
    gcs_sysids : iterable of int, optional
        System ids allowed to command over the ground links (default: any).
    params : ParamRegistry, optional
        The autopilot's parameters (default: a fresh :func:`default_registry`); ``hil-fc``
        passes the one it served while booting.
    land_at_s : float, optional
        Simulated time (s) at which to land, at that control step (``--land-at``).
    """

    def __init__(
        self,
        law: Any,
        sim_url: str = DEFAULT_SIM_URL,
        gcs_urls: Iterable[str] = DEFAULT_GCS_URLS,
        estimator: Any = None,
        baud: int = 921600,
        log_interval_s: float = 10.0,
        signing_key: bytes | None = None,
        gcs_sysids: Iterable[int] | None = None,
        params: ParamRegistry | None = None,
        land_at_s: float | None = None,
    ) -> None:
        load_flight_stack()
        self.land_at_s = land_at_s
        self._landed_at = False  # --land-at done in this simulation
        self.autopilot = Autopilot(list(gcs_urls), health=tm.SensorHealth(timeout_s=SIM_STALL_S),
                                   signing_key=signing_key, gcs_sysids=gcs_sysids,
                                   params=params)
        self.autopilot.sm.on_transition = self._on_transition
        self.law = LawAdapter(law, self.autopilot.params)
        self.autopilot.attitude_setpoint_of = self.law.current_attitude_setpoint
        self.estimator = estimator if estimator is not None else TruthEstimator()
        self.truth_mode = isinstance(self.estimator, TruthEstimator)
        self.sim = Link(
            sim_url, baud=baud, name="sim", timeout_s=1.0, on_invalid=self._on_invalid_sim
        )
        self.log_interval_s = log_interval_s
        self.estimate_error = {"samples": 0, **{f"{a}_{k}": 0.0 for a in ("max", "sumsq")
                                                for k in ("attitude_deg", "position_m",
                                                          "velocity_mps")}}
        self.counts = {
            "sensor_steps": 0, "gps": 0, "truth": 0, "no_estimate_steps": 0, "sim_restarts": 0,
            "sim_stalls": 0, "sim_losses": 0, "implausible_position": 0,
        }  # fmt: skip
        self._last_sensor_wall: float | None = None
        self._sample_gap_s = math.inf  # wall time between the last two sensor batches
        self._truth_usec = -1  # time stamp of the last truth flown on (-1: none yet)
        self._lockstep_spin_s = lockstep_spin_s()  # 0 under SCHED_FIFO (hil/realtime.py)
        self._sim_lost_at: float | None = None  # wall time the loss was reported
        self._stalled = False  # sensors silent beyond SIM_STALL_S (health cleared)
        self._stall_text_at = -math.inf
        self._stalls_untold = 0  # stalls since the last "simulator stalled" text
        self._sim_hb_next = 0.0
        self.stop_event = threading.Event()
        self._last_cmd: ActuatorCommand | None = None
        self._sim_connects = 0
        self._apply_transition = self.autopilot._on_transition

    # ------------------------------------------------------------------ simulator messages

    def _on_transition(self, tr: Transition) -> None:
        self._apply_transition(tr)
        if tr.new is FlightState.TAKING_OFF and tr.old is not FlightState.TAKING_OFF:
            self.law.reset()

    def _on_invalid_sim(self, msg: Any, reason: str) -> None:
        # Keep a lockstep plant going: answer a refused sample with the previous command.
        if msg.get_type() == "HIL_SENSOR" and self._last_cmd is not None:
            cmd = self._last_cmd
            self._send(ActuatorCommand(cmd.throttle, cmd.roll, cmd.pitch, cmd.yaw, cmd.armed,
                                       int(msg.time_usec)))  # fmt: skip

    def _send(self, cmd: ActuatorCommand) -> None:
        self._last_cmd = cmd
        self.sim.send_fields(HIL_ACTUATOR_CONTROLS, hil_actuator_controls_fields(cmd))

    def handle_sim(self, msgs: list[Any], now: float) -> None:
        """Apply one batch from the simulator: GPS and truth first, then each sensor step.

        hil-plant sends HIL_STATE_QUATERNION right behind its HIL_SENSOR (PlantServer's
        ``send_sensors``): flying on the truth, a sample waits for its truth (at most
        ``TRUTH_WAIT_S``, and only once a truth has come at all)."""
        sensors: list[Any] = []
        truth = self._sort_sim(msgs, sensors, now)
        if self.truth_mode and sensors and self._truth_usec >= 0 and (
                self._truth_usec < sensors[-1].time_usec):
            more = self.sim.poll(TRUTH_WAIT_S, spin_s=min(TRUTH_WAIT_S, self._lockstep_spin_s))
            self._sort_sim(more, sensors, now)
        for m in sensors:
            self.control_step(m, now)
        if truth is not None:
            # after the answer went out (off the lockstep's critical path), and against the
            # estimate of the same sample, not the one before it
            self._estimate_error(truth)
        if sensors:
            if self._last_sensor_wall is not None:
                self._sample_gap_s = now - self._last_sensor_wall
            last, self._last_sensor_wall = self._last_sensor_wall, now
            if self._stalled:
                self._sensors_back(now - last)

    def _sensors_back(self, gap_s: float) -> None:
        """Samples again after ``gap_s`` (s, wall) of silence: a loss's recovery (NOTICE) or a
        short stall (WARNING, rate-limited)."""
        self._stalled = False
        if self._sim_lost_at is not None:
            self._sim_lost_at = None
            self._report_sim(mavlink2.MAV_SEVERITY_NOTICE,
                             f"simulator back after {gap_s:.2f} s: sensors healthy")
            return
        now = time.monotonic()
        if now - self._stall_text_at < STALL_TEXT_INTERVAL_S:
            self._stalls_untold += 1
            log.info("simulator stalled %.2f s (sensors back)", gap_s)
            return
        more = f", {self._stalls_untold} more before" if self._stalls_untold else ""
        self._stall_text_at, self._stalls_untold = now, 0
        self._report_sim(mavlink2.MAV_SEVERITY_WARNING,
                         f"simulator stalled {gap_s:.2f} s{more}: sensors back")

    def _sort_sim(self, msgs: list[Any], sensors: list[Any], now: float) -> Any:
        """GPS and (flying on it) truth applied, HIL_SENSOR appended to ``sensors``; returns
        the last truth message when not flying on it (for the estimate's error)."""
        truth = None
        for m in msgs:
            kind = m.get_type()
            if kind == "HIL_SENSOR":
                sensors.append(m)
            elif kind == "HIL_GPS":
                self._gps(m, now)
            elif kind == "HIL_STATE_QUATERNION":
                if self.truth_mode:
                    self._truth(m)
                else:
                    truth = m
        return truth

    def check_sim(self, now: float) -> None:
        """Simulator watchdog (call every loop turn): report a lost and a regained plant, and
        send the 1 Hz HEARTBEAT on the simulator link."""
        if now >= self._sim_hb_next:
            self._sim_hb_next = now + SIM_HEARTBEAT_S
            self.sim.send(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3))  # fmt: skip
        last = self._last_sensor_wall
        if last is None or self._sim_lost_at is not None:
            return
        silent = now - last
        if silent <= SIM_STALL_S:
            return
        ap = self.autopilot
        if not self._stalled:  # the health bits are cleared now: the ground sees it at once
            self._stalled = True
            self.counts["sim_stalls"] += 1
            ap.broadcast(ap.build(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, now))
        if silent > SIM_LOSS_S:
            self._sim_lost_at = now
            self.counts["sim_losses"] += 1
            self._report_sim(mavlink2.MAV_SEVERITY_CRITICAL,
                             f"simulator lost: no sensors for {silent:.2f} s, not commanding")

    def _report_sim(self, severity: int, text: str) -> None:
        log.warning(text)
        ap = self.autopilot
        ap.statustext(severity, text)
        ap.broadcast(ap.build(mavlink2.MAVLINK_MSG_ID_SYS_STATUS, time.monotonic()))

    def _gps(self, m: Any, now: float) -> None:
        self.counts["gps"] += 1
        self.autopilot.health.gps(now, m.fix_type)
        self.autopilot.note_gps(m)
        if m.fix_type < 3:
            return
        gps = hil_gps_to_gps(m)
        if self.autopilot.origin is None and not self.truth_mode:
            self.autopilot.set_origin(Home(gps.lat_deg, gps.lon_deg, gps.alt_m))
        if self.autopilot.origin is not None:
            pos = geodetic_to_ned(self.autopilot.origin, gps.lat_deg, gps.lon_deg, gps.alt_m)
            if self._implausible(pos):
                return
            self.estimator.update_gps(gps, pos)

    def _implausible(self, pos_ned: np.ndarray) -> bool:
        n, e, d = pos_ned.tolist() if type(pos_ned) is np.ndarray else map(float, pos_ned)
        far = math.hypot(n, e) > _MAX_HORIZONTAL_M or abs(d) > _MAX_VERTICAL_M
        if far:
            self.counts["implausible_position"] += 1
            if self.counts["implausible_position"] in (1, 10, 100, 1000):
                log.warning("position %.0f km from the origin refused (%d times)",
                            float(np.linalg.norm(pos_ned)) / 1000.0,
                            self.counts["implausible_position"])  # fmt: skip
        return far

    def _truth(self, m: Any) -> None:
        self.counts["truth"] += 1
        self._truth_usec = m.time_usec
        ap = self.autopilot
        if ap.origin is None:
            ap.set_origin(Home(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3))
        truth = hil_state_to_truth(m, ap.origin)
        if self._implausible(truth.pos_ned):
            return
        self.estimator.update_truth(truth)

    def control_step(self, m: Any, now: float) -> ActuatorCommand:
        """One lockstep step for one HIL_SENSOR; returns the command sent."""
        self.counts["sensor_steps"] += 1
        ap = self.autopilot
        imu = hil_sensor_to_imu(m)
        t = imu.time_s
        connects = self.sim.connects
        reconnected, self._sim_connects = connects != self._sim_connects, connects
        back = ap.sim_time_s - t
        if back > SIM_RESTART_S or (reconnected and back > 0.0):
            self._simulation_restarted(t)
        ap.health.imu(now, m.fields_updated)
        estimator = self.estimator
        estimator.update_imu(imu)
        estimate = _as_estimate(estimator.estimate())
        healthy = getattr(estimator, "healthy", None)
        ok = estimate is not None and (healthy() if healthy is not None else True)
        ap.update_vehicle(t, estimate, ok)
        sm = ap.sm
        if self.land_at_s is not None and t >= self.land_at_s and not self._landed_at:
            self._land_at(t)
        armed = sm.armed
        out = _NO_OUTPUT
        if armed:
            target = sm.target()
            if target is not None:
                if estimate is not None:
                    out = self.law.step(t, estimate, target)
                else:
                    self.counts["no_estimate_steps"] += 1
                    out = self.law.last
        cmd = ActuatorCommand(out[0], out[1], out[2], out[3], armed, int(m.time_usec))
        self._send(cmd)
        ap.actuator = cmd
        # The automatic transitions on this sample's estimate (take-off altitude reached,
        # touch-down, failsafes) after the answer went out, off the lockstep's critical path:
        # they take effect from the next sample's target, 4 ms later, as PX4's navigator
        # output reaches its controllers on their next cycle.
        ap.update_state_machine(now)
        # (issue 14) the estimator is told whether the vehicle is in the air (never stationary
        # there), as PX4's estimator hears the land detector
        set_in_air = getattr(estimator, "set_in_air", None)
        if set_in_air is not None:
            set_in_air(sm.state.in_air)
        return cmd

    def _land_at(self, t_s: float) -> None:
        """``--land-at``: land at this control step if in the air (once per simulation), as
        the offline simulation does at a scenario's ``land_at``."""
        sm = self.autopilot.sm
        if not sm.state.in_air:
            return
        self._landed_at = True
        outcome = sm.land(self.autopilot.status())
        log.info("--land-at %.3f s: land at t = %.3f s: %s", self.land_at_s, t_s, outcome)
        self.autopilot.statustext(mavlink2.MAV_SEVERITY_INFO,
                                  f"landing at t={t_s:.3f} s (land-at {self.land_at_s:g} s)")

    def _simulation_restarted(self, t_s: float) -> None:
        """Simulation time went back: a new simulation. Start over as after a reboot."""
        ap = self.autopilot
        log.warning("simulation time went back %.3f -> %.3f s: new simulation, resetting",
                    ap.sim_time_s, t_s)  # fmt: skip
        self.counts["sim_restarts"] += 1
        self._truth_usec = -1
        self._landed_at = False
        ap.sim_time_s = t_s
        ap.sm.disarm(ap.status(), force=True)
        ap.origin = ap.home = ap.home_ned = None
        ap.estimate = None
        if self.truth_mode:
            self.estimator = TruthEstimator()
        elif hasattr(self.estimator, "reset"):
            self.estimator.reset()
        self.law.reset()
        ap.statustext(mavlink2.MAV_SEVERITY_WARNING, "simulation restarted: disarmed, reset")

    # ------------------------------------------------------------------ loop

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``stop_event`` is set (or ``duration_s`` of wall time passed)."""
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_log = time.monotonic() + self.log_interval_s
        log.info(
            "hil-fc: sim %s, gcs %s, estimate from %s", self.sim.url,
            [gl.link.url for gl in self.autopilot.links],
            "truth" if self.truth_mode else type(self.estimator).__name__,
        )  # fmt: skip
        try:
            while not self.stop_event.is_set():
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                try:
                    # busy-poll for the next sample while the plant races in lockstep (its
                    # samples then come well inside a period; waking from select costs more)
                    racing = self._sample_gap_s < RACING_GAP_S
                    msgs = self.sim.poll(0.002, spin_s=self._lockstep_spin_s if racing else 0.0)
                    if msgs:
                        self.handle_sim(msgs, time.monotonic())
                    self.check_sim(time.monotonic())
                except Exception:  # noqa: BLE001 - keep flying whatever a message did
                    log.exception("simulator message handling failed")
                self.autopilot.step(time.monotonic())
                if now >= next_log:
                    next_log = now + self.log_interval_s
                    self.log_counters()
        finally:
            self.log_counters()

    def _estimate_error(self, m: Any) -> None:
        """With a real estimator, compare its estimate with the plant's ground truth
        (HIL_STATE_QUATERNION, when the plant sends it) and keep the error statistics."""
        est = self.autopilot.estimate
        origin = self.autopilot.origin
        if est is None or origin is None or self.autopilot.sim_time_s != m.time_usec * 1e-6:
            return  # compared only with the estimate of the same sample
        truth = hil_state_to_truth(m, origin)
        w, x, y, z = est.quat.tolist()
        tw, tx, ty, tz = truth.quat.tolist()
        att_deg = math.degrees(2.0 * math.acos(min(1.0, abs(w * tw + x * tx + y * ty + z * tz))))
        n, e_, d = est.pos_ned.tolist()
        tn, te, td = truth.pos_ned.tolist()
        pos_m = math.hypot(n - tn, e_ - te, d - td)
        n, e_, d = est.vel_ned.tolist()
        tn, te, td = truth.vel_ned.tolist()
        vel_ms = math.hypot(n - tn, e_ - te, d - td)
        e = self.estimate_error
        e["samples"] += 1
        for (max_key, sumsq_key), v in zip(_ERROR_KEYS, (att_deg, pos_m, vel_ms), strict=True):
            if v > e[max_key]:
                e[max_key] = v
            e[sumsq_key] += v * v

    def log_counters(self) -> None:
        """Log every counter (links, law, loop) and the estimate's error against truth."""
        self.sim.log_counters()
        self.autopilot.log_counters()
        e = self.estimate_error
        if e["samples"]:
            n = e["samples"]
            log.info("estimate vs truth over %d samples: attitude rms %.2f max %.2f deg, "
                     "position rms %.2f max %.2f m, velocity rms %.2f max %.2f m/s", n,
                     math.sqrt(e["sumsq_attitude_deg"] / n), e["max_attitude_deg"],
                     math.sqrt(e["sumsq_position_m"] / n), e["max_position_m"],
                     math.sqrt(e["sumsq_velocity_mps"] / n), e["max_velocity_mps"])
        log.info(
            "fc: %s law: %s",
            " ".join(f"{k}={v}" for k, v in self.counts.items()),
            " ".join(f"{k}={v}" for k, v in self.law.counts.items()),
        )

    def close(self) -> None:
        """Close every link."""
        self.sim.close()
        self.autopilot.close()


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="hil-fc", description=__doc__.split("\n\n")[0])
    p.add_argument("--sim", default=DEFAULT_SIM_URL, help="simulator link (pymavlink string)")
    p.add_argument("--baud", type=positive_int, default=921600,
                   help="serial baud rate of --sim")
    p.add_argument(
        "--gcs", action="append", default=None, metavar="URL",
        help="ground-station link, repeatable (default: udpout:127.0.0.1:14550 and :14540)",
    )  # fmt: skip
    p.add_argument("--truth", action="store_true", help="use HIL_STATE_QUATERNION as estimate")
    p.add_argument("--law", type=factory_spec, default=DEFAULT_LAW,
                   help="control law factory MODULE:CALLABLE (the default reads the gains file "
                        "$SAUCER_GAINS, else ./saucer_gains.json)")
    p.add_argument("--estimator", type=factory_spec, default=DEFAULT_ESTIMATOR,
                   help="estimator MODULE:CALLABLE")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="stop after this many s (wall clock, from when the kernels are in)")
    p.add_argument("--land-at", type=positive_float, metavar="SECONDS",
                   help="land at this simulated time, at that control step (as a scenario's "
                        "land_at offline; hil-demo passes its --land-at)")
    p.add_argument("--log-interval", type=positive_float, default=10.0,
                   help="counter log period (s)")
    p.add_argument("--log-level", default="INFO", type=str.upper,
                   choices=["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"])
    p.add_argument(
        "--signing-key", metavar="FILE", type=readable_file,
        help="MAVLink 2 signing on the ground links: FILE holds the 32-byte key (raw, or 64 hex "
             "digits); unsigned or badly signed commands are then refused",
    )  # fmt: skip
    p.add_argument(
        "--gcs-sysid", type=sysid, action="append", metavar="ID",
        help="ground-station system id allowed to command, repeatable (default: any)",
    )  # fmt: skip
    add_priority_argument(p)
    p.add_argument(
        "--bind", metavar="ADDR",
        help="address a listening --sim/--gcs string (tcpin:, udpin:) may bind beyond loopback "
             "(default 127.0.0.1 only); see docs/safety.md",
    )  # fmt: skip
    return p


def _gains_file() -> Path | None:
    """The gains file the default law reads, if one is named or present (its content is
    checked by controller.design.load_gains, with the kernels)."""
    named = os.environ.get("SAUCER_GAINS")
    path = Path(named or "saucer_gains.json")
    return path if named or path.exists() else None


def load_kernels(law_spec: str = DEFAULT_LAW, estimator_spec: str | None = DEFAULT_ESTIMATOR
                 ) -> tuple[Any, Any]:
    """Import and build what ``hil-fc`` flies with, compiling its kernels (or loading them
    from numba's cache): the autopilot and geodesy, the control law, the estimator (None for
    ``estimator_spec`` None: ground truth). Returns (law, estimator).

    Raises
    ------
    KernelLoadError
        If the law or the estimator cannot be built; the message names which and why.
    """
    load_flight_stack()
    from plant.geodesy import local_geodetic

    # the geodesy the first fix, truth and position telemetry need, compiled now, not in the
    # first seconds of the lockstep
    home = Home(47.0, 8.0, 500.0)
    geodetic_to_ned(home, 47.0, 8.0, 500.0)
    local = local_geodetic(home)
    local.geodetic(1.0, 1.0, -1.0)
    local.to_ned(47.0, 8.0, 500.0)
    try:
        law = load_factory(law_spec)()
    except Exception as exc:  # noqa: BLE001 - a plug-in may raise anything: one line, exit 2
        raise KernelLoadError(f"control law {law_spec}: {_why(exc)}") from exc
    estimator = None
    if estimator_spec is not None:
        try:
            estimator = load_factory(estimator_spec)()
        except ImportError as exc:
            log.warning("estimator %s not available (%s): using ground truth", estimator_spec,
                        exc)
        except Exception as exc:  # noqa: BLE001
            raise KernelLoadError(f"estimator {estimator_spec}: {_why(exc)}") from exc
    return law, estimator


class KernelLoadError(RuntimeError):
    """The control law or the estimator could not be built (bad gains file, plug-in error)."""


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    first = text[0] if text else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil-fc``; returns the exit code.

    Start-up as PX4's (:mod:`hil.startup`): the ground links open and heartbeat within 2 s,
    reporting the vehicle not ready (arming refused, "Preflight Fail: ...") while the kernels
    load in a thread; then the links are handed over to the autopilot and the simulator link
    opens."""
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    gains = _gains_file() if args.law == DEFAULT_LAW else None
    if gains is not None and (problem := input_file_problem(gains, "gains file")):
        return fail("hil-fc", problem)
    try:
        sched = apply_priority(args.rt_priority, "hil-fc")
        sim_url = listen_url(args.sim, args.bind)
        gcs_urls = [listen_url(u, args.bind) for u in args.gcs or DEFAULT_GCS_URLS]
        key = read_signing_key(args.signing_key) if args.signing_key else None
    except (OSError, ValueError) as exc:
        print(f"hil-fc: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    holder: list[FlightController] = []

    def on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()
        if holder:
            holder[0].stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        boot_links = [Link(u, source_system=1, source_component=1, name=f"gcs {u}",
                           accept_sysid=lambda s: s != 1, timeout_s=2.0, signing_key=key)
                      for u in gcs_urls]  # as hil.autopilot.autopilot opens them
    except (LinkError, OSError) as exc:
        print(f"hil-fc: cannot open a ground link: {exc}", file=sys.stderr)
        return 2
    cold = announce_compile("hil-fc")
    registry = default_registry()
    booting = BootingAutopilot(boot_links, "booting, kernels " + ("compiling" if cold
                                                                  else "loading"),
                               registry, args.gcs_sysid)
    loader = KernelLoader("hil-fc", lambda: load_kernels(
        args.law, None if args.truth else args.estimator))
    booting.step(0.0)  # the first HEARTBEAT before the loader takes the interpreter's lock
    loader.start()
    while not loader.ready() and not stop.is_set():
        booting.step(0.05)
    if loader.error is not None or not loader.ready():
        for link in boot_links:
            link.close()
        if loader.error is None:
            return 0  # stopped by a signal while booting
        exc = loader.error
        print(f"hil-fc: {exc if isinstance(exc, KernelLoadError) else _why(exc)}",
              file=sys.stderr)
        return 2
    law, estimator = loader.result
    log.info("hil-fc: kernels in after %.1f s (%d command(s) refused while booting)",
             loader.elapsed_s, booting.counts["commands_refused"])
    try:  # the autopilot takes over the ground links as they are (their partners kept)
        fc = FlightController(
            law, sim_url=sim_url, gcs_urls=boot_links, estimator=estimator, baud=args.baud,
            log_interval_s=args.log_interval, signing_key=key, gcs_sysids=args.gcs_sysid,
            params=registry, land_at_s=args.land_at,
        )  # fmt: skip
    except (LinkError, OSError) as exc:
        print(f"hil-fc: cannot open the simulator link: {exc}", file=sys.stderr)
        for link in boot_links:
            link.close()
        return 2
    holder.append(fc)
    if stop.is_set():
        fc.stop_event.set()
    settle()
    log.info("hil-fc: %s", sched)
    try:
        fc.run(args.duration)
    finally:
        fc.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
