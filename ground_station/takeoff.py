"""Take-off and landing commands through MAVSDK (the native ``mavsdk`` binding, no server).

The take-off of the paper's §IV.B ("the take-off command launched by computer monitoring
software"): wait for the autopilot and its health, set ``MIS_TAKEOFF_ALT``, arm, take off, and
follow the altitude until it is reached. Every step's result is printed in words; a refused or
timed-out step ends with one of the exit codes below.
"""

from __future__ import annotations

import asyncio
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

# Loopback by default (the FC sends to 127.0.0.1:14540); "udpin://0.0.0.0:14540" listens on all
# interfaces. Note "udp://127.0.0.1:..." never connects: MAVSDK needs udpin:// to listen.
DEFAULT_URL = "udpin://127.0.0.1:14540"

EXIT_OK = 0
EXIT_NO_AUTOPILOT = 2  # no autopilot heartbeat within the timeout, or the link failed
EXIT_NOT_HEALTHY = 3  # autopilot found, health checks not all OK within the timeout
EXIT_DENIED = 4  # the autopilot refused a command (denied, unsupported, busy, ...)
EXIT_TIMEOUT = 5  # a command got no answer, or the altitude / landing was not reached in time
EXIT_FAILED = 6  # a command failed for another reason

EXIT_CODES_HELP = f"""exit codes:
  {EXIT_OK}  success
  {EXIT_NO_AUTOPILOT}  no autopilot found within the timeout (or the connection failed)
  {EXIT_NOT_HEALTHY}  autopilot found but its health checks did not all pass in time
  {EXIT_DENIED}  the autopilot refused a command (denied, unsupported, busy)
  {EXIT_TIMEOUT}  a command was not answered, or the altitude/landing was not reached in time
  {EXIT_FAILED}  a command failed for another reason
"""

# MAVSDK ActionResult names -> (words, exit code).
_ACTION_RESULTS: dict[str, tuple[str, int]] = {
    "SUCCESS": ("accepted", EXIT_OK),
    "UNKNOWN": ("failed for an unknown reason", EXIT_FAILED),
    "NO_SYSTEM": ("could not be sent: no autopilot connected", EXIT_NO_AUTOPILOT),
    "CONNECTION_ERROR": ("could not be sent: connection error", EXIT_NO_AUTOPILOT),
    "BUSY": ("refused: the autopilot is busy", EXIT_DENIED),
    "COMMAND_DENIED": ("refused: the autopilot denied the command", EXIT_DENIED),
    "COMMAND_DENIED_LANDED_STATE_UNKNOWN": (
        "refused: the autopilot does not know whether it has landed",
        EXIT_DENIED,
    ),
    "COMMAND_DENIED_NOT_LANDED": ("refused: the vehicle has not landed", EXIT_DENIED),
    "TIMEOUT": ("timed out: the autopilot did not answer", EXIT_TIMEOUT),
    "VTOL_TRANSITION_SUPPORT_UNKNOWN": ("refused: VTOL transition support unknown", EXIT_DENIED),
    "NO_VTOL_TRANSITION_SUPPORT": ("refused: no VTOL transition support", EXIT_DENIED),
    "PARAMETER_ERROR": ("failed: parameter error", EXIT_FAILED),
    "UNSUPPORTED": ("refused: the autopilot does not support it", EXIT_DENIED),
    "FAILED": ("failed: the autopilot reported failure", EXIT_FAILED),
    "INVALID_ARGUMENT": ("failed: invalid argument", EXIT_FAILED),
}


def describe_result(result_name: str) -> tuple[str, int]:
    """Words and exit code for a MAVSDK ``ActionResult`` name (e.g. ``"COMMAND_DENIED"``)."""
    return _ACTION_RESULTS.get(result_name, (f"failed ({result_name})", EXIT_FAILED))


class StepError(Exception):
    """A step of the take-off or landing did not succeed; carries the exit code."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class Progress:
    """Where the messages go (stdout by default); tests swap it for a list."""

    write: Callable[[str], None] = print

    def __call__(self, text: str) -> None:
        self.write(text)


async def _action(what: str, coro, say: Progress) -> None:
    from mavsdk.plugins.action import ActionError

    say(f"{what}...")
    try:
        await coro
    except ActionError as err:
        words, code = describe_result(err.result.name)
        raise StepError(f"{what}: {words} ({err.result.name})", code) from err
    say(f"{what}: accepted")


async def _connect(url: str, timeout: float, say: Progress):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    sdk = Mavsdk(config)
    say(f"connecting on {url}...")
    try:
        await sdk.add_any_connection(url)
    except MavsdkConnectionError as err:
        sdk.destroy()
        raise StepError(f"cannot open {url}: {err}", EXIT_NO_AUTOPILOT) from err
    system = await sdk.first_autopilot(timeout_s=timeout)
    if system is None:
        sdk.destroy()
        raise StepError(f"no autopilot heard on {url} within {timeout:g} s", EXIT_NO_AUTOPILOT)
    say(f"autopilot found (system {await system.get_system_id()})")
    return sdk, system


async def _wait_healthy(telemetry, timeout: float, say: Progress) -> None:
    say("waiting for health checks (gyro, accel, mag, local/global position, home)...")
    deadline = time.monotonic() + timeout
    last = None
    gen = telemetry.subscribe_health()
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                health = await asyncio.wait_for(gen.__anext__(), remaining)
            except TimeoutError:
                break
            last = health
            if all(
                getattr(health, name)
                for name in (
                    "is_gyrometer_calibration_ok",
                    "is_accelerometer_calibration_ok",
                    "is_magnetometer_calibration_ok",
                    "is_local_position_ok",
                    "is_global_position_ok",
                    "is_home_position_ok",
                )
            ):
                say("health: all OK")
                return
    finally:
        await gen.aclose()
    failing = (
        "no health report"
        if last is None
        else ", ".join(
            name.removeprefix("is_").removesuffix("_ok").replace("_", " ")
            for name in vars(last)
            if name.startswith("is_") and name != "is_armable" and not getattr(last, name)
        )
    )
    raise StepError(f"health checks not OK after {timeout:g} s: {failing}", EXIT_NOT_HEALTHY)


# MAVSDK LandedState values (mavsdk.plugins.telemetry.LandedState), by name to keep the import
# of the native binding inside the commands.
_LANDED_WORDS = {0: "landed state unknown", 1: "on the ground", 2: "in the air",
                 3: "taking off", 4: "landing"}
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4


@dataclass
class Update:
    """One telemetry update: its value and when it arrived (``time.monotonic()``, s)."""

    value: object
    at: float


class VehicleWatch:
    """Armed state, landed state and position as MAVSDK's subscriptions deliver them.

    MAVSDK's ``armed()``, ``in_air()``, ``landed_state()`` and ``position()`` return defaults
    (disarmed, on the ground, NaN) until the first message that carries them arrives, and a
    value read right after a command may predate it. So the commands here judge the vehicle
    only on updates that arrived: :meth:`first` waits for the first armed (HEARTBEAT) and
    landed-state (EXTENDED_SYS_STATE) updates, and :meth:`after` gives a value only if it
    arrived after a given time (the command's acknowledgement).
    """

    def __init__(self, telemetry) -> None:
        self.latest: dict[str, Update] = {}
        self._changed = asyncio.Event()
        subscriptions = {"armed": telemetry.subscribe_armed(),
                         "landed": telemetry.subscribe_landed_state(),
                         "position": telemetry.subscribe_position()}
        self._tasks = [asyncio.create_task(self._follow(name, gen))
                       for name, gen in subscriptions.items()]

    async def _follow(self, name: str, gen) -> None:
        try:
            async for value in gen:
                if name == "landed":
                    value = int(value.value)
                self.latest[name] = Update(value, time.monotonic())
                self._changed.set()
        finally:
            await gen.aclose()

    async def close(self) -> None:
        """Stop the subscriptions."""
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def after(self, name: str, t0: float):
        """The latest ``armed``, ``landed`` (a LandedState number) or ``position`` if it
        arrived after ``t0`` (``time.monotonic()``), else None."""
        update = self.latest.get(name)
        return update.value if update is not None and update.at > t0 else None

    def altitude(self, t0: float = -math.inf) -> float:
        """Relative altitude (m) of the latest position that arrived after ``t0``, else NaN."""
        position = self.after("position", t0)
        return math.nan if position is None else position.relative_altitude_m

    def describe(self, t0: float = -math.inf) -> str:
        """The vehicle in words, from the updates that arrived after ``t0``."""
        armed, landed = self.after("armed", t0), self.after("landed", t0)
        altitude = self.altitude(t0)
        words = [f"altitude {altitude:5.2f} m" if math.isfinite(altitude) else "altitude ?",
                 "armed ?" if armed is None else ("armed" if armed else "disarmed"),
                 "landed state ?" if landed is None else _LANDED_WORDS.get(landed, str(landed))]
        return ", ".join(words)

    async def until(self, ready: Callable[[], object], timeout: float,
                    say: Progress | None = None, t0: float = -math.inf):
        """Wait until ``ready()`` is true on the updates (printing :meth:`describe` every
        0.5 s if ``say``); return its value, or None after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        last_print = -math.inf
        while True:
            value = ready()
            now = time.monotonic()
            if say is not None and now - last_print >= 0.5 and not value:
                say(self.describe(t0))
                last_print = now
            if value:
                return value
            remaining = deadline - now
            if remaining <= 0:
                return None
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), min(remaining, 0.5))
            except TimeoutError:
                pass

    async def first(self, timeout: float, say: Progress) -> None:
        """Wait for the first armed and landed-state updates; StepError if they do not come."""
        got = await self.until(lambda: "armed" in self.latest and "landed" in self.latest,
                               timeout)
        if not got:
            missing = [what for name, what in (("armed", "armed state (HEARTBEAT)"),
                                               ("landed", "landed state (EXTENDED_SYS_STATE)"))
                       if name not in self.latest]
            raise StepError(f"no {' or '.join(missing)} from the autopilot within "
                            f"{timeout:g} s", EXIT_NO_AUTOPILOT)
        say(f"vehicle: {self.describe()}")


def _in_air(landed: object) -> bool:
    return landed in (IN_AIR, TAKING_OFF, LANDING)


async def _follow_takeoff(watch: VehicleWatch, target: float, t_ack: float, timeout: float,
                          say: Progress) -> float:
    """Wait until the updates after the take-off's ACK show the vehicle in the air within 5 %
    (or 0.2 m) of ``target`` m; return the altitude."""
    tolerance = max(0.2, 0.05 * target)

    def reached():
        if watch.after("armed", t_ack) is False:
            raise StepError("the vehicle disarmed during the take-off", EXIT_FAILED)
        altitude = watch.altitude(t_ack)
        if watch.after("landed", t_ack) in (IN_AIR, TAKING_OFF) and altitude >= target - tolerance:
            return altitude
        return None

    altitude = await watch.until(reached, timeout, say, t_ack)
    if altitude is None:
        raise StepError(f"take-off accepted but altitude {target:g} m not reached within "
                        f"{timeout:g} s ({watch.describe(t_ack)})", EXIT_TIMEOUT)
    say(f"altitude {altitude:.2f} m reached")
    return altitude


async def takeoff_async(
    altitude: float, *, url: str = DEFAULT_URL, timeout: float = 30.0, say: Progress | None = None
) -> int:
    """Take off to ``altitude`` m; return the exit code (see ``EXIT_*``).

    The vehicle's state is judged only on telemetry that arrived (see :class:`VehicleWatch`):
    a vehicle already in the air is refused, the arm counts once a heartbeat after its ACK
    says armed, and the altitude is reached once positions and the landed state that came
    after the take-off's ACK say so."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    say = say or Progress()
    sdk = watch = None
    try:
        sdk, system = await _connect(url, timeout, say)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        watch = VehicleWatch(telemetry)
        await _wait_healthy(telemetry, timeout, say)  # a booting autopilot has no landed state
        await watch.first(timeout, say)
        if _in_air(watch.after("landed", -math.inf)):
            raise StepError(f"the vehicle is already in the air ({watch.describe()})",
                            EXIT_DENIED)
        await _action(
            f"set take-off altitude {altitude:g} m", action.set_takeoff_altitude(altitude), say
        )
        await _action("arm", action.arm(), say)
        t_arm = time.monotonic()
        if not await watch.until(lambda: watch.after("armed", t_arm), timeout):
            raise StepError(f"arm accepted but the vehicle did not report armed within "
                            f"{timeout:g} s", EXIT_TIMEOUT)
        await _action("take off", action.takeoff(), say)
        await _follow_takeoff(watch, altitude, time.monotonic(), timeout, say)
        return EXIT_OK
    except StepError as err:
        say(f"error: {err}")
        return err.exit_code
    finally:
        if watch is not None:
            await watch.close()
        if sdk is not None:
            sdk.destroy()


async def wait_landed(watch: VehicleWatch, t_ack: float, timeout: float,
                      say: Progress) -> bool:
    """Wait until the landed state and the armed state that arrived after ``t_ack`` are on the
    ground and disarmed; False after ``timeout`` s."""
    return bool(await watch.until(
        lambda: watch.after("landed", t_ack) == ON_GROUND and watch.after("armed", t_ack) is False,
        timeout, say, t_ack))


async def land_async(
    *, url: str = DEFAULT_URL, timeout: float = 60.0, say: Progress | None = None
) -> int:
    """Land where the vehicle is and wait until it reports on the ground and disarmed.

    "Landed" is reported only on a landed state ON_GROUND and a disarmed heartbeat that both
    arrived after the land command's ACK (see :class:`VehicleWatch`)."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    say = say or Progress()
    sdk = watch = None
    try:
        sdk, system = await _connect(url, timeout, say)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        watch = VehicleWatch(telemetry)
        await watch.first(timeout, say)
        if watch.after("landed", -math.inf) == ON_GROUND and not watch.after("armed", -math.inf):
            say("already on the ground and disarmed: nothing to land")
            return EXIT_OK
        await _action("land", action.land(), say)
        if not await wait_landed(watch, time.monotonic(), timeout, say):
            raise StepError(f"not landed and disarmed within {timeout:g} s "
                            f"({watch.describe()})", EXIT_TIMEOUT)
        say(f"landed and disarmed ({watch.describe()})")
        return EXIT_OK
    except StepError as err:
        say(f"error: {err}")
        return err.exit_code
    finally:
        if watch is not None:
            await watch.close()
        if sdk is not None:
            sdk.destroy()


def run_takeoff(altitude: float, url: str, timeout: float) -> int:
    """Blocking entry point for ``hil-gcs takeoff``."""
    return asyncio.run(takeoff_async(altitude, url=url, timeout=timeout, say=Progress(_out)))


def run_land(url: str, timeout: float) -> int:
    """Blocking entry point for ``hil-gcs land``."""
    return asyncio.run(land_async(url=url, timeout=timeout, say=Progress(_out)))


def _out(text: str) -> None:
    print(text, flush=True)
    sys.stdout.flush()
