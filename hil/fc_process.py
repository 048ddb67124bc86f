"""``hil-fc``: the flight-control computer, connected to the plant like PX4 is.

The plant is the simulator server (``--sim``, default ``tcp:127.0.0.1:4560``; or ``udpin:``, or a
serial device with ``--baud``). Each HIL_SENSOR (250 Hz) is one control step in lockstep: the
estimate is updated, the flight state machine advances, the control law runs against the
state machine's target, and HIL_ACTUATOR_CONTROLS goes back at once with the armed and lockstep
flags and the sensor's ``time_usec``. HIL_GPS feeds the estimator and GPS_RAW_INT;
HIL_STATE_QUATERNION is the estimate with ``--truth``. Towards ground stations (``--gcs``,
repeatable) the :class:`hil.autopilot.autopilot.Autopilot` speaks PX4's dialect of MAVLink.

Simulator watchdog: HIL_SENSOR silent for ``SIM_LOSS_S`` (wall clock) means the plant died or
stalled: the flight controller, which only ever answers sensor samples, has stopped commanding;
it says so to the ground (STATUSTEXT CRITICAL, SYS_STATUS with the sensor health bits cleared)
and reports the recovery when samples return. A 1 Hz HEARTBEAT goes to the plant, so that a
UDP simulator (``udpin:``) learns where to send. Ground links: ``--signing-key`` (MAVLink 2
signing), ``--gcs-sysid`` (allow-list), ``--bind`` (listeners beyond loopback), see
``docs/safety.md``.

Interfaces expected from the controller package (duck-typed, so ``controller`` never imports
``hil``):

* control law, loaded by ``--law MODULE:CALLABLE`` (default ``controller.law:make_law``): the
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
import signal
import threading
import time
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

from hil.autopilot import telemetry as tm
from hil.autopilot.autopilot import DEFAULT_GCS_URLS, Autopilot, Estimate
from hil.autopilot.params import ParamRegistry, Tunable
from hil.autopilot.state_machine import FlightState, Target, Transition
from hil.link import Link, LinkError, listen_url, read_signing_key
from hil.wire import (
    ActuatorCommand,
    command_to_hil_actuator_controls,
    hil_gps_to_gps,
    hil_sensor_to_imu,
    hil_state_to_truth,
    mavlink2,
)
from plant.geodesy import Home, geodetic_to_ned
from plant.readings import GpsReading, ImuReading, TruthSample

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
DEFAULT_LAW = "controller.law:make_law"
DEFAULT_ESTIMATOR = "controller.estimator:make_estimator"
SIM_RESTART_S = 0.5  # sim time going back more than this (or at all after a reconnection): restart
TRUTH_MAX_AGE_S = 0.1  # truth older than this (sim time) makes the truth estimator unhealthy
SIM_LOSS_S = 0.08  # HIL_SENSOR silence (wall clock) that means the simulator is lost
MAX_RANGE_M = (100_000.0, 10_000.0)  # a fix or truth farther from the origin (horizontal,
# vertical, m) is refused: it would be a teleport, and a home there would be out of range
SIM_HEARTBEAT_S = 1.0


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
    if isinstance(raw, Estimate):  # ours (truth): only the checks
        arrays = (raw.pos_ned, raw.vel_ned, raw.quat, raw.rates)
        if not np.isfinite(np.concatenate(arrays)).all() or len(raw.quat) != 4:
            return None
        return raw
    try:
        e = Estimate(
            float(getattr(raw, "time_s", math.nan)),
            np.asarray(raw.pos_ned, dtype=float).reshape(3),
            np.asarray(raw.vel_ned, dtype=float).reshape(3),
            np.asarray(raw.quat, dtype=float).reshape(4),
            np.asarray(raw.rates, dtype=float).reshape(3),
        )
    except (AttributeError, TypeError, ValueError):
        return None
    arrays = (e.pos_ned, e.vel_ned, e.quat, e.rates)
    if not all(np.isfinite(a).all() for a in arrays):
        return None
    if abs(float(np.linalg.norm(e.quat)) - 1.0) > 0.1:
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

    def reset(self) -> None:
        """Reset the law's internal state (called at each take-off)."""
        self.last = (0.0, 0.0, 0.0, 0.0)
        reset = getattr(self.law, "reset", None)
        if reset is not None:
            reset()

    def step(self, t_s: float, estimate: Estimate, target: Target) -> tuple[float, ...]:
        """One control step: (throttle 0..1, roll, pitch, yaw -1..1)."""
        self.counts["steps"] += 1
        try:
            if self._controller_style:
                raw = self._update_controller_style(t_s, estimate, target)
            else:
                raw = self.law.update(t_s, estimate, target)
            if hasattr(raw, "throttle"):
                sp = getattr(raw, "attitude_setpoint", None)
                if sp is not None and len(sp) == 3 and all(math.isfinite(v) for v in sp):
                    self.attitude_setpoint = tuple(float(v) for v in sp)
                raw = (raw.throttle, raw.roll, raw.pitch, raw.yaw)
            out = tuple(float(v) for v in raw)
        except Exception:  # noqa: BLE001 - the law must not take the flight controller down
            self.counts["errors"] += 1
            if self.counts["errors"] in (1, 10, 100):
                log.exception("control law failed (%d times)", self.counts["errors"])
            return self.last
        if len(out) != 4 or not all(math.isfinite(v) for v in out):
            self.counts["non_finite"] += 1
            return self.last
        clipped = (
            min(1.0, max(0.0, out[0])),
            min(1.0, max(-1.0, out[1])),
            min(1.0, max(-1.0, out[2])),
            min(1.0, max(-1.0, out[3])),
        )
        if clipped != out:
            self.counts["saturated"] += 1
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
    gcs_urls : sequence of str
        Ground-station links.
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
    ) -> None:
        self.autopilot = Autopilot(list(gcs_urls), health=tm.SensorHealth(timeout_s=SIM_LOSS_S),
                                   signing_key=signing_key, gcs_sysids=gcs_sysids)
        self.autopilot.sm.on_transition = self._on_transition
        self.law = LawAdapter(law, self.autopilot.params)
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
            "sim_losses": 0, "implausible_position": 0,
        }  # fmt: skip
        self._last_sensor_wall: float | None = None
        self._sim_lost_at: float | None = None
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
        self.sim.send(command_to_hil_actuator_controls(cmd, lockstep=True))

    def handle_sim(self, msgs: list[Any], now: float) -> None:
        """Apply one batch from the simulator: GPS and truth first, then each sensor step."""
        sensors = []
        for m in msgs:
            kind = m.get_type()
            if kind == "HIL_SENSOR":
                sensors.append(m)
            elif kind == "HIL_GPS":
                self._gps(m, now)
            elif kind == "HIL_STATE_QUATERNION":
                self._truth(m)
        for m in sensors:
            self.control_step(m, now)
        if sensors:
            self._last_sensor_wall = now
            if self._sim_lost_at is not None:
                gap = now - self._sim_lost_at + SIM_LOSS_S
                self._sim_lost_at = None
                self._report_sim(mavlink2.MAV_SEVERITY_NOTICE,
                                 f"simulator back after {gap:.2f} s: sensors healthy")

    def check_sim(self, now: float) -> None:
        """Simulator watchdog (call every loop turn): report a lost and a regained plant, and
        send the 1 Hz HEARTBEAT on the simulator link."""
        if now >= self._sim_hb_next:
            self._sim_hb_next = now + SIM_HEARTBEAT_S
            self.sim.send(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                mavlink2.MAV_STATE_ACTIVE, 3))  # fmt: skip
        last = self._last_sensor_wall
        if last is None or self._sim_lost_at is not None or now - last <= SIM_LOSS_S:
            return
        self._sim_lost_at = now
        self.counts["sim_losses"] += 1
        self._report_sim(mavlink2.MAV_SEVERITY_CRITICAL,
                         f"simulator lost: no sensors for {now - last:.2f} s, not commanding")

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
        far = (math.hypot(float(pos_ned[0]), float(pos_ned[1])) > MAX_RANGE_M[0]
               or abs(float(pos_ned[2])) > MAX_RANGE_M[1])  # fmt: skip
        if far:
            self.counts["implausible_position"] += 1
            if self.counts["implausible_position"] in (1, 10, 100, 1000):
                log.warning("position %.0f km from the origin refused (%d times)",
                            float(np.linalg.norm(pos_ned)) / 1000.0,
                            self.counts["implausible_position"])  # fmt: skip
        return far

    def _truth(self, m: Any) -> None:
        if not self.truth_mode:
            self._estimate_error(m)
            return
        self.counts["truth"] += 1
        if self.autopilot.origin is None:
            self.autopilot.set_origin(Home(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3))
        truth = hil_state_to_truth(m, self.autopilot.origin)
        if self._implausible(truth.pos_ned):
            return
        self.estimator.update_truth(truth)

    def control_step(self, m: Any, now: float) -> ActuatorCommand:
        """One lockstep step for one HIL_SENSOR; returns the command sent."""
        self.counts["sensor_steps"] += 1
        ap = self.autopilot
        imu = hil_sensor_to_imu(m)
        connects = self.sim.counters()["connects"]
        reconnected, self._sim_connects = connects != self._sim_connects, connects
        back = ap.sim_time_s - imu.time_s
        if back > SIM_RESTART_S or (reconnected and back > 0.0):
            self._simulation_restarted(imu.time_s)
        ap.health.imu(now, m.fields_updated)
        self.estimator.update_imu(imu)
        estimate = _as_estimate(self.estimator.estimate())
        healthy = getattr(self.estimator, "healthy", None)
        ok = estimate is not None and (healthy() if healthy is not None else True)
        ap.update_vehicle(imu.time_s, estimate, ok)
        ap.update_state_machine(now)
        target = ap.sm.target()
        out = (0.0, 0.0, 0.0, 0.0)
        if ap.sm.armed and target is not None:
            if estimate is not None:
                out = self.law.step(imu.time_s, estimate, target)
            else:
                self.counts["no_estimate_steps"] += 1
                out = self.law.last
        cmd = ActuatorCommand(*out, armed=ap.sm.armed, time_usec=int(m.time_usec))
        self._send(cmd)
        ap.actuator = cmd
        ap.attitude_setpoint = self.law.attitude_setpoint
        return cmd

    def _simulation_restarted(self, t_s: float) -> None:
        """Simulation time went back: a new simulation. Start over as after a reboot."""
        ap = self.autopilot
        log.warning("simulation time went back %.3f -> %.3f s: new simulation, resetting",
                    ap.sim_time_s, t_s)  # fmt: skip
        self.counts["sim_restarts"] += 1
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
                    msgs = self.sim.poll(0.002)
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
        if est is None or origin is None:
            return
        truth = hil_state_to_truth(m, origin)
        qe, qt = np.asarray(est.quat, float), truth.quat
        att_deg = math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(qe, qt))))))
        pos_m = float(np.linalg.norm(np.asarray(est.pos_ned) - truth.pos_ned))
        vel_ms = float(np.linalg.norm(np.asarray(est.vel_ned) - truth.vel_ned))
        e = self.estimate_error
        e["samples"] += 1
        for k, v in (("attitude_deg", att_deg), ("position_m", pos_m), ("velocity_mps", vel_ms)):
            e[f"max_{k}"] = max(e[f"max_{k}"], v)
            e[f"sumsq_{k}"] += v * v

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
    p = argparse.ArgumentParser(prog="hil-fc", description=__doc__.split("\n\n")[0])
    p.add_argument("--sim", default=DEFAULT_SIM_URL, help="simulator link (pymavlink string)")
    p.add_argument("--baud", type=int, default=921600, help="serial baud rate of --sim")
    p.add_argument(
        "--gcs", action="append", default=None, metavar="URL",
        help="ground-station link, repeatable (default: udpout:127.0.0.1:14550 and :14540)",
    )  # fmt: skip
    p.add_argument("--truth", action="store_true", help="use HIL_STATE_QUATERNION as estimate")
    p.add_argument("--law", default=DEFAULT_LAW, help="control law factory MODULE:CALLABLE")
    p.add_argument("--estimator", default=DEFAULT_ESTIMATOR, help="estimator MODULE:CALLABLE")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")
    p.add_argument("--log-interval", type=float, default=10.0, help="counter log period (s)")
    p.add_argument("--log-level", default="INFO")
    p.add_argument(
        "--signing-key", metavar="FILE",
        help="MAVLink 2 signing on the ground links: FILE holds the 32-byte key (raw, or 64 hex "
             "digits); unsigned or badly signed commands are then refused",
    )  # fmt: skip
    p.add_argument(
        "--gcs-sysid", type=int, action="append", metavar="ID",
        help="ground-station system id allowed to command, repeatable (default: any)",
    )  # fmt: skip
    p.add_argument(
        "--bind", metavar="ADDR",
        help="address a listening --sim/--gcs string (tcpin:, udpin:) may bind beyond loopback "
             "(default 127.0.0.1 only); see docs/safety.md",
    )  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``hil-fc``; returns the exit code."""
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        law = load_factory(args.law)()
    except ImportError as exc:
        log.error("control law %s not available: %s (give --law MODULE:CALLABLE)", args.law, exc)
        return 2
    try:
        sim_url = listen_url(args.sim, args.bind)
        gcs_urls = [listen_url(u, args.bind) for u in args.gcs or DEFAULT_GCS_URLS]
        key = read_signing_key(args.signing_key) if args.signing_key else None
    except (OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    if args.gcs_sysid and not all(1 <= s <= 255 for s in args.gcs_sysid):
        log.error("--gcs-sysid must be 1..255")
        return 2
    estimator = None
    if not args.truth:
        try:
            estimator = load_factory(args.estimator)()
        except ImportError as exc:
            log.warning("estimator %s not available (%s): using ground truth", args.estimator, exc)
    try:
        fc = FlightController(
            law, sim_url=sim_url, gcs_urls=gcs_urls, estimator=estimator, baud=args.baud,
            log_interval_s=args.log_interval, signing_key=key, gcs_sysids=args.gcs_sysid,
        )  # fmt: skip
    except (LinkError, OSError) as exc:
        log.error("cannot open a link: %s", exc)
        return 2

    def stop(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        fc.stop_event.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        fc.run(args.duration)
    finally:
        fc.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
