"""Start-up like PX4: ``hil-plant`` and ``hil-fc`` open their links and send HEARTBEAT within
2 s of their start, whatever numba's cache holds.

Their compiled kernels (the plant's physics and sensors, the control law, the estimator, the
geodesy) take 10-30 s to compile on a cold cache: a new user, or any change to the compiled
sources, since the cache is keyed by their hash (:mod:`plant._jit`). So each process opens its
links with modules that import no numba (this one, :mod:`hil.link`, :mod:`hil.wire`), prints one
line when the cache is cold, and loads its kernels in a :class:`KernelLoader` thread while the
main thread keeps the links alive:

* ``hil-plant`` serves its simulator port (accepts the flight controller, HEARTBEAT at 1 Hz)
  and starts streaming sensors once its kernels are in;
* ``hil-fc`` is a :class:`BootingAutopilot` on its ground links, as PX4 is before its sensors
  and estimator are up: HEARTBEAT with MAV_STATE_BOOT, SYS_STATUS with no sensor healthy and
  the pre-arm check failing, every command answered TEMPORARILY_REJECTED, an arm command also
  with a STATUSTEXT in PX4's words ("Preflight Fail: ..."). It connects to the simulator once
  its kernels are in.

``python -m hil.startup`` compiles both processes' kernels into the cache ahead of a first run
(``make warm``, run once after the install by ``make test`` and ``make demo``).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from plant import _jit

__all__ = [
    "BootingAutopilot",
    "KernelLoader",
    "announce_compile",
    "is_warm",
    "mark_warm",
]

log = logging.getLogger(__name__)

# Wall time (s) a cold start's kernels took here on 2 cores (the low end with the machine to
# itself, the high end shared with a test suite), to tell a user what to expect;
# `python -m hil.startup` prints what they take on the machine it runs on.
COLD_LOAD_S = {"hil-plant": (15, 60), "hil-fc": (20, 120), "hil-sim": (30, 180)}
BOOT_SYSID, BOOT_COMPID = 1, 1  # the autopilot's ids (hil.autopilot.autopilot.SYSID, COMPID)
BOOT_STATUS_PERIOD_S = 1.0  # HEARTBEAT and SYS_STATUS while booting (PX4: 1 Hz heartbeat)
ARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM


def _stamp(process: str) -> Path:
    # numba files its cache entries under each source file's path, so a second checkout of
    # the same sources (a clean clone) shares the folder but none of its entries: the stamp
    # names the checkout too
    import hashlib

    root = str(Path(__file__).resolve().parent.parent).encode()
    return _jit.cache_dir() / f"warm-{process}-{hashlib.sha256(root).hexdigest()[:12]}"


def is_warm(process: str) -> bool:
    """Whether ``process`` has loaded its kernels from the current cache folder before (the
    folder is named after the compiled sources' hash, so any change to them makes it cold)."""
    return _stamp(process).exists()


def mark_warm(process: str) -> None:
    """Note that ``process``'s kernels are in the cache (never raises: the note is advice)."""
    try:
        path = _stamp(process)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch()
    except OSError as exc:
        log.debug("cannot mark the kernel cache warm: %s", exc)


def announce_compile(process: str) -> bool:
    """Print one line (stderr) if ``process`` is about to compile its kernels for the first
    run with these sources; returns whether it is."""
    if is_warm(process):
        return False
    lo, hi = COLD_LOAD_S[process]
    print(f"{process}: first run with these sources: compiling the numba kernels, about "
          f"{lo}-{hi} s (once; links are up meanwhile; cache {_jit.cache_dir()})",
          file=sys.stderr, flush=True)
    return True


class KernelLoader(threading.Thread):
    """Runs ``load()`` (imports, compiles, builds) in a daemon thread; the caller's thread keeps
    the links alive meanwhile and picks up :attr:`result` (or :attr:`error`) when
    :meth:`ready`. A daemon, so that a signal during a compile still ends the process."""

    def __init__(self, process: str, load: Callable[[], Any]) -> None:
        super().__init__(name=f"{process} kernels", daemon=True)
        self.process = process
        self._load = load
        self.result: Any = None
        self.error: BaseException | None = None
        self.elapsed_s = 0.0
        self._done = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        try:
            self.result = self._load()
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            self.error = exc
        else:
            mark_warm(self.process)
        finally:
            self.elapsed_s = time.monotonic() - t0
            self._done.set()

    def ready(self, timeout_s: float = 0.0) -> bool:
        """Whether the load has finished (successfully or not), waiting up to ``timeout_s``."""
        return self._done.wait(timeout_s)


class BootingAutopilot:
    """``hil-fc`` on its ground links while its kernels load: PX4 before its sensors and
    estimator are up (commander's init state).

    HEARTBEAT (1 Hz): PX4, quadrotor, disarmed, MAV_STATE_BOOT. SYS_STATUS (1 Hz): the sensors
    present and enabled, none healthy, the pre-arm check failing. COMMAND_LONG and COMMAND_INT
    for us: COMMAND_ACK TEMPORARILY_REJECTED (try again later); an arm command also gets a
    STATUSTEXT CRITICAL ``"Preflight Fail: <reason>"`` (at most one a second). Parameters are
    served from boot, as PX4's parameter server is: ``registry`` is handed to the autopilot
    afterwards, with what was set meanwhile (the control law's tunables join it then). No
    missions before the autopilot runs.

    Parameters
    ----------
    links : list of hil.link.Link
        The ground links, opened as the autopilot opens them (system 1, component 1).
    reason : str
        Why arming is refused (PX4's wording follows "Preflight Fail: "; at most 34 chars).
    registry : hil.autopilot.params.ParamRegistry
        The autopilot's parameters.
    gcs_sysids : iterable of int, optional
        Systems allowed to write parameters (as the autopilot's ``gcs_sysids``; default any).
    """

    def __init__(self, links: list[Any], reason: str, registry: Any,
                 gcs_sysids: Any = None) -> None:
        from hil.autopilot.heartbeat import MAV_TYPE, base_mode, custom_mode
        from hil.autopilot.params import ParamProtocol
        from hil.wire import mavlink2

        self.links = links
        self.reason = reason
        self.params = ParamProtocol(registry)
        self.gcs_sysids = None if gcs_sysids is None else frozenset(int(x) for x in gcs_sysids)
        self._m = m = mavlink2
        s = m
        sensors = (s.MAV_SYS_STATUS_SENSOR_3D_GYRO | s.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | s.MAV_SYS_STATUS_SENSOR_3D_MAG | s.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | s.MAV_SYS_STATUS_SENSOR_GPS | s.MAV_SYS_STATUS_PREARM_CHECK)
        self._heartbeat = m.MAVLink_heartbeat_message(
            MAV_TYPE, m.MAV_AUTOPILOT_PX4, base_mode(False), custom_mode(4, 3),  # AUTO.LOITER
            m.MAV_STATE_BOOT, 3)  # fmt: skip
        self._sys_status = m.MAVLink_sys_status_message(
            sensors, sensors, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)  # fmt: skip
        self._next_status = 0.0
        self._text_at = -1.0
        self.counts = {"commands_refused": 0, "arm_refused": 0, "params": 0}

    def step(self, timeout_s: float) -> None:
        """Send what is due and answer what came, waiting up to ``timeout_s`` for input."""
        now = time.monotonic()
        if now >= self._next_status:
            self._next_status = now + BOOT_STATUS_PERIOD_S
            for link in self.links:
                link.send(self._heartbeat)
                link.send(self._sys_status)
        wait = timeout_s / max(1, len(self.links))
        for link in self.links:
            for msg in link.poll(wait):
                self._handle(link, msg)

    def _handle(self, link: Any, msg: Any) -> None:
        kind = msg.get_type()
        if kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if msg.target_system not in (0, BOOT_SYSID) or (
                    kind == "PARAM_SET" and self.gcs_sysids is not None
                    and msg.get_srcSystem() not in self.gcs_sysids):
                return
            self.counts["params"] += 1
            answers, refusal = self.params.handle(msg)
            for answer in answers:
                link.send(answer)
            if refusal is not None:
                log.info("parameter request refused while booting: %s", refusal)
            return
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        if msg.target_system not in (0, BOOT_SYSID):
            return
        m = self._m
        self.counts["commands_refused"] += 1
        link.send(m.MAVLink_command_ack_message(
            msg.command, m.MAV_RESULT_TEMPORARILY_REJECTED, 0, 0, msg.get_srcSystem(),
            msg.get_srcComponent()))  # fmt: skip
        if msg.command == ARM and kind == "COMMAND_LONG" and msg.param1 == 1.0:
            self.counts["arm_refused"] += 1
            now = time.monotonic()
            if now - self._text_at >= 1.0:
                self._text_at = now
                text = f"Preflight Fail: {self.reason}"[:50]
                link.send(m.MAVLink_statustext_message(m.MAV_SEVERITY_CRITICAL,
                                                       text.encode("ascii", "replace")))
                log.warning("arming refused: %s", text)
