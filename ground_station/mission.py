"""``hil-gcs mission FILE.plan``: fly a QGroundControl plan through MAVSDK.

Read and check the ``.plan`` (JSON: ``mission.items`` of ``SimpleItem`` with ``command``,
``frame``, ``params[7]``, ``autoContinue``; ``mission.plannedHomePosition``), each refusal naming
the item; connect (as ``hil-gcs takeoff`` does), wait for the health checks, upload with
MAVSDK's ``mission_raw`` plugin, arm, start, report each item as it is reached, and wait until the
vehicle has landed and disarmed. The saucer's own limits (:func:`hil.autopilot.mission.
check_item`: speeds up to 40 km/h, the supported items and frames) are checked before the upload,
so that a plan the flight controller would refuse fails here with the same words.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ground_station import takeoff as tk
from hil.cli_args import positive_float

if TYPE_CHECKING:  # imported where used: they pull in numpy, scipy and numba (seconds)
    from hil.autopilot.mission import WireItem
    from plant.geodesy import Home

__all__ = ["EXIT_BAD_PLAN", "Plan", "PlanError", "add_cli", "fly_plan_async", "load_plan"]

EXIT_BAD_PLAN = 7  # the .plan file is missing, not JSON, or holds an item the saucer cannot fly
EXIT_CODES_HELP = tk.EXIT_CODES_HELP + (
    f"  {EXIT_BAD_PLAN}  the plan file is missing or invalid (the message names the item)\n"
)
NAV_NAMES = {
    16: "waypoint", 19: "loiter", 20: "return to launch", 21: "land", 22: "take-off",
    178: "speed",
}  # fmt: skip


class PlanError(ValueError):
    """The plan file cannot be flown; the message says where and why."""


@dataclass(frozen=True)
class Plan:
    """A mission read from a ``.plan``: items as on the wire, and the planned home (or None)."""

    items: list[WireItem]
    home: Home | None
    path: Path


def _number(value: object, where: str) -> float:
    if value is None:
        return math.nan  # QGroundControl writes NaN as null
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanError(f"{where}: {value!r} is not a number")
    return float(value)


def _item(raw: object, seq: int, where: str) -> WireItem:
    from hil.autopilot.mission import GLOBAL_FRAMES, WireItem, command_name

    if not isinstance(raw, dict):
        raise PlanError(f"{where}: not an object")
    kind = raw.get("type", "SimpleItem")
    if kind != "SimpleItem":
        complex_type = raw.get("complexItemType", kind)
        raise PlanError(f"{where}: {complex_type} items are not supported (only SimpleItem; "
                        "convert surveys and patterns to waypoints in QGroundControl)")  # fmt: skip
    for key in ("command", "frame", "params"):
        if key not in raw:
            raise PlanError(f"{where}: no '{key}'")
    command, frame = raw["command"], raw["frame"]
    if not isinstance(command, int) or isinstance(command, bool) or command < 0:
        raise PlanError(f"{where}: command {command!r} is not a MAV_CMD number")
    where = f"{where} ({command_name(command)})"
    if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
        raise PlanError(f"{where}: frame {frame!r} is not a MAV_FRAME number")
    params = raw["params"]
    if not isinstance(params, list) or len(params) != 7:
        raise PlanError(f"{where}: params must be a list of 7 numbers (or null)")
    p = [_number(v, f"{where}: param{k + 1}") for k, v in enumerate(params)]
    if math.isnan(p[6]) and isinstance(raw.get("Altitude"), int | float):
        p[6] = float(raw["Altitude"])
    auto = raw.get("autoContinue", True)
    if not isinstance(auto, bool):
        raise PlanError(f"{where}: autoContinue {auto!r} is not true or false")
    if frame in GLOBAL_FRAMES:
        lat, lon = p[4], p[5]
        if not (math.isfinite(lat) and math.isfinite(lon)):
            lat = lon = 0.0
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise PlanError(f"{where}: latitude {lat:g} / longitude {lon:g} out of range")
        x, y = round(lat * 1e7), round(lon * 1e7)
    else:
        x = round(p[4]) if math.isfinite(p[4]) else 0
        y = round(p[5]) if math.isfinite(p[5]) else 0
    return WireItem(seq, frame, command, int(seq == 0), int(auto), p[0], p[1], p[2], p[3],
                    int(x), int(y), p[6])  # fmt: skip


def load_plan(path: str | Path) -> Plan:
    """Read and check a QGroundControl ``.plan``.

    Raises
    ------
    PlanError
        If the file is missing, not JSON, not a plan, or an item cannot be flown by the saucer
        (the message names the item: its number in the plan, from 1, and its command).
    """
    from hil.autopilot.mission import check_item
    from plant.geodesy import Home

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlanError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(f"{path}: not a JSON file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f'{path}: not a QGroundControl plan (fileType must be "Plan")')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise PlanError(f"{path}: no mission.items list")
    if not mission["items"]:
        raise PlanError(f"{path}: the mission has no items")
    home = None
    planned = mission.get("plannedHomePosition")
    if planned is not None:
        try:
            home = Home(*(float(v) for v in planned[:3]))
        except (TypeError, ValueError, IndexError) as exc:
            raise PlanError(f"{path}: plannedHomePosition {planned!r}: {exc}") from None
    items = []
    for k, raw in enumerate(mission["items"]):
        items.append(_item(raw, k, f"{path.name}: item {k + 1}"))
    for item in items:
        refusal = check_item(item, home, None if home is None else home.alt_m)
        if refusal is not None:
            text = refusal.reason.removeprefix(f"item {item.seq}")  # renumbered from 1
            raise PlanError(f"{path.name}: item {item.seq + 1}{text} ({refusal.result_name})")
    return Plan(items, home, path)


def describe(item: WireItem) -> str:
    """One line for an item: what it is and where."""
    from hil.autopilot.mission import GLOBAL_FRAMES, command_name

    name = NAV_NAMES.get(item.command, command_name(item.command).lower())
    if item.command == 178:
        return f"{name} {item.param2:g} m/s"
    if item.frame in GLOBAL_FRAMES and not item.here:
        return f"{name} {item.lat_deg:.7f} {item.lon_deg:.7f} {item.z:g} m"
    return name


async def _status_texts(telemetry, texts: list[str]) -> None:
    try:
        async for st in telemetry.subscribe_status_text():
            texts.append(st.text)
    except asyncio.CancelledError:
        pass


def _reason(texts: list[str]) -> str:
    for text in reversed(texts):
        if "rejected" in text.lower() or "refused" in text.lower():
            return f": {text}"
    return ""


async def fly_plan_async(
    plan: Plan,
    *,
    url: str = tk.DEFAULT_URL,
    timeout: float = 30.0,
    mission_timeout: float = 900.0,
    say: tk.Progress | None = None,
) -> int:
    """Upload ``plan``, arm, start it and follow it until landed and disarmed; the exit code."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    say = say or tk.Progress()
    sdk = watch = None
    texts: list[str] = []
    listener = None
    try:
        sdk, system = await tk._connect(url, timeout, say)
        action, telemetry = ActionAsync(system), TelemetryAsync(system)
        mission = MissionRawAsync(system)
        listener = asyncio.create_task(_status_texts(telemetry, texts))
        watch = tk.VehicleWatch(telemetry)
        await tk._wait_healthy(telemetry, timeout, say)
        await watch.first(timeout, say)
        raw = [MissionItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1,
                           i.param2, i.param3, i.param4, i.x, i.y, i.z, 0)
               for i in plan.items]  # fmt: skip
        say(f"uploading {len(raw)} items from {plan.path.name}...")
        try:
            await mission.upload_mission(raw)
        except MissionRawError as err:
            await asyncio.sleep(0.3)  # the STATUSTEXT with the reason follows the MISSION_ACK
            raise tk.StepError(f"upload refused ({err.result.name}){_reason(texts)}",
                               tk.EXIT_DENIED) from err  # fmt: skip
        say("upload: accepted")
        if not watch.after("armed", -math.inf):
            await tk._action("arm", action.arm(), say)
        say("start mission...")
        try:
            await mission.start_mission()
        except MissionRawError as err:
            await asyncio.sleep(0.3)
            raise tk.StepError(f"start refused ({err.result.name}){_reason(texts)}",
                               tk.EXIT_DENIED) from err  # fmt: skip
        say("start mission: accepted")
        await _follow(plan, mission, watch, time.monotonic(), mission_timeout, say)
        return tk.EXIT_OK
    except tk.StepError as err:
        say(f"error: {err}")
        return err.exit_code
    finally:
        if listener is not None:
            listener.cancel()
        if watch is not None:
            await watch.close()
        if sdk is not None:
            sdk.destroy()


async def _follow(plan: Plan, mission, watch: tk.VehicleWatch, t_start: float, timeout: float,
                  say: tk.Progress) -> None:
    """Report items as the progress passes them; return once landed and disarmed, judged on
    the landed and armed states that arrived after the start's ACK at ``t_start``."""
    total = len(plan.items)
    deadline = time.monotonic() + timeout
    done = 0
    finished_at = None
    while time.monotonic() < deadline:
        progress = await mission.mission_progress()
        while done < min(progress.current, total):
            say(f"item {done + 1}/{total} reached: {describe(plan.items[done])}")
            done += 1
        if done >= total and finished_at is None:
            finished_at = time.monotonic()
            say("mission finished")
        down = (watch.after("landed", t_start) == tk.ON_GROUND
                and watch.after("armed", t_start) is False)
        if done >= total and down:
            say("landed and disarmed")
            return
        if 0 < done < total and down:
            raise tk.StepError(f"vehicle disarmed on the ground after item {done} of {total}",
                               tk.EXIT_FAILED)  # fmt: skip
        await asyncio.sleep(0.1)
    raise tk.StepError(f"mission not finished and landed within {timeout:g} s "
                       f"({done} of {total} items reached)", tk.EXIT_TIMEOUT)  # fmt: skip


def run_mission(args: argparse.Namespace) -> int:
    """Blocking entry point of ``hil-gcs mission``."""
    say = tk.Progress(tk._out)
    try:
        plan = load_plan(args.plan)
    except PlanError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_PLAN
    say(f"{plan.path.name}: {len(plan.items)} items")
    for item in plan.items:
        say(f"  {item.seq + 1}: {describe(item)}")
    if args.check:
        return tk.EXIT_OK
    return asyncio.run(fly_plan_async(plan, url=args.connect, timeout=args.timeout,
                                      mission_timeout=args.mission_timeout, say=say))  # fmt: skip


def add_cli(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``mission`` on the ``hil-gcs`` subcommands."""
    p = sub.add_parser(
        "mission",
        help="fly a QGroundControl .plan through MAVSDK",
        description="Check a QGroundControl .plan, upload it (MAVSDK mission_raw), arm, start\n"
        "it, report each item reached, and wait until landed and disarmed.",
        epilog=EXIT_CODES_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("plan", help="the .plan file (QGroundControl JSON)")
    p.add_argument("--connect", default=tk.DEFAULT_URL,
                   help=f"MAVSDK connection URL (default {tk.DEFAULT_URL})")  # fmt: skip
    p.add_argument("--timeout", type=positive_float, default=30.0,
                   help="time allowed to connect, get healthy, and per command (30 s)")  # fmt: skip
    p.add_argument("--mission-timeout", type=positive_float, default=900.0,
                   help="time allowed for the whole mission and landing (900 s)")  # fmt: skip
    p.add_argument("--check", action="store_true", help="only read and check the plan")
    p.set_defaults(func=run_mission)
    return p
