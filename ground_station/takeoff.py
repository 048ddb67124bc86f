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


async def _follow_altitude(telemetry, target: float, timeout: float, say: Progress) -> float:
    """Print the relative altitude until within 5 % (or 0.2 m) of ``target``; return it."""
    tolerance = max(0.2, 0.05 * target)
    deadline = time.monotonic() + timeout
    last_print = 0.0
    altitude = math.nan
    gen = telemetry.subscribe_position()
    try:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            try:
                position = await asyncio.wait_for(gen.__anext__(), remaining)
            except TimeoutError:
                break
            altitude = position.relative_altitude_m
            now = time.monotonic()
            if now - last_print >= 0.5:
                say(f"altitude {altitude:5.2f} m of {target:g} m")
                last_print = now
            if math.isfinite(altitude) and altitude >= target - tolerance:
                say(f"altitude {altitude:.2f} m reached")
                return altitude
    finally:
        await gen.aclose()
    raise StepError(
        f"take-off accepted but altitude {target:g} m not reached within {timeout:g} s "
        f"(last {altitude:.2f} m)",
        EXIT_TIMEOUT,
    )


async def takeoff_async(
    altitude: float, *, url: str = DEFAULT_URL, timeout: float = 30.0, say: Progress | None = None
) -> int:
    """Take off to ``altitude`` m; return the exit code (see ``EXIT_*``)."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    say = say or Progress()
    sdk = None
    try:
        sdk, system = await _connect(url, timeout, say)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        await _wait_healthy(telemetry, timeout, say)
        await _action(
            f"set take-off altitude {altitude:g} m", action.set_takeoff_altitude(altitude), say
        )
        await _action("arm", action.arm(), say)
        await _action("take off", action.takeoff(), say)
        await _follow_altitude(telemetry, altitude, timeout, say)
        return EXIT_OK
    except StepError as err:
        say(f"error: {err}")
        return err.exit_code
    finally:
        if sdk is not None:
            sdk.destroy()


async def land_async(
    *, url: str = DEFAULT_URL, timeout: float = 60.0, say: Progress | None = None
) -> int:
    """Land where the vehicle is and wait until it reports on the ground and disarmed."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    say = say or Progress()
    sdk = None
    try:
        sdk, system = await _connect(url, timeout, say)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        await _action("land", action.land(), say)
        deadline = time.monotonic() + timeout
        last_print = 0.0
        while time.monotonic() < deadline:
            position = await telemetry.position()
            armed = await telemetry.armed()
            in_air = await telemetry.in_air()
            if time.monotonic() - last_print >= 0.5:
                say(f"altitude {position.relative_altitude_m:5.2f} m, armed {armed}")
                last_print = time.monotonic()
            if not in_air and not armed:
                say("landed and disarmed")
                return EXIT_OK
            await asyncio.sleep(0.2)
        raise StepError(f"not landed and disarmed within {timeout:g} s", EXIT_TIMEOUT)
    except StepError as err:
        say(f"error: {err}")
        return err.exit_code
    finally:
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
