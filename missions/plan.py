"""QGroundControl plans (``.plan``, JSON) flown as missions: ``uavsar fly PATH.plan``.

A plan is read twice: here, before anything flies, to refuse what the autopilots cannot fly (a
`PlanError` names the item and why), and in flight by MAVSDK's own importer
(``mission_raw.import_qgroundcontrol_mission``), whose items go up with the MAVLink mission
protocol (``mission_raw.upload_mission``); then the vehicle arms and flies them in AUTO.MISSION
(``mission_raw.start_mission``).

What a plan may hold (`PLAN_COMMANDS`): take-off, waypoints (hold time, acceptance radius, yaw),
loiter for a time, change of speed, land, return to launch. Survey and structure-scan items
(``ComplexItem``) and any other command are refused. A plan's positions are latitude and
longitude: GPS-denied, the autopilot places them with its local origin (the embedded autopilot's
``GeoOrigin``; PX4: the EKF origin set as a ground station does, ``docs/px4.md``).

Phases for the report: ``takeoff`` (start of the mission until its take-off item is done),
``pass`` for every straight level leg flown across the heading between two waypoints (the
synthetic-array acceptance is counted over them), ``land`` from the landing item (or the end of the mission) to the disarm.
"""

from __future__ import annotations

import asyncio
import json
import math
import types
from dataclasses import dataclass
from pathlib import Path

from missions import MissionFileError

PLAN_COMMANDS: dict[int, str] = {16: "NAV_WAYPOINT", 19: "NAV_LOITER_TIME", 20: "NAV_RETURN_TO_LAUNCH",
                                 21: "NAV_LAND", 22: "NAV_TAKEOFF", 178: "DO_CHANGE_SPEED"}
"""MAV_CMD values a plan may hold: the ones both autopilots fly in AUTO.MISSION here."""

POSITION_COMMANDS = frozenset({16, 19, 21, 22})
"""Items that place the vehicle (latitude, longitude, altitude in ``params[4:7]``)."""

MAX_PLAN_BYTES = 5_000_000
"""A plan of 1000 items is about 300 kB of JSON; more is not a plan."""
MAX_PLAN_ITEMS = 1000
"""MAVLink missions hold up to 65535 items; a flight of this harness needs tens."""
LEVEL_LEG_M = 0.05
"""Two waypoints whose altitudes differ by less than this make a level leg [m]."""
MIN_LEG_M = 1.0
"""Legs shorter than this are not counted as passes (the synthetic array needs 0.5 s of motion
at the gate's 0.3-0.7 m/s) [m]."""
FRAMES = frozenset({0, 3})
"""MAV_FRAME_GLOBAL (altitude above mean sea level) and MAV_FRAME_GLOBAL_RELATIVE_ALT (above home)."""


class PlanError(MissionFileError):
    """A ``.plan`` file that is not a plan the autopilots can fly; the message names item and reason."""


@dataclass(frozen=True)
class PlanItem:
    """One simple item of a plan, as read (``seq`` counts from 0 in the file's order)."""

    seq: int
    command: int
    frame: int
    params: tuple[float, ...]

    @property
    def is_position(self) -> bool:
        return self.command in POSITION_COMMANDS

    @property
    def lat_lon_alt(self) -> tuple[float, float, float]:
        return self.params[4], self.params[5], self.params[6]


def read_plan(path: str | Path) -> list[PlanItem]:
    """The plan's simple items, checked: JSON ``fileType: Plan``, ``mission.items`` of
    ``SimpleItem`` with a known command, a known frame, finite positions. Raises `PlanError`."""
    p = Path(path)
    if not p.is_file():
        raise PlanError(f"{p}: no such plan file")
    if p.stat().st_size > MAX_PLAN_BYTES:
        raise PlanError(f"{p}: {p.stat().st_size} bytes; a plan is at most {MAX_PLAN_BYTES}")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PlanError(f"{p}: not a QGroundControl plan (JSON): {exc}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{p}: not a QGroundControl plan (no \"fileType\": \"Plan\")")
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list) or not items:
        raise PlanError(f"{p}: the plan has no mission items (mission.items)")
    if len(items) > MAX_PLAN_ITEMS:
        raise PlanError(f"{p}: {len(items)} mission items; at most {MAX_PLAN_ITEMS}")
    out = []
    for i, it in enumerate(items):
        where = f"{p}: mission item {i + 1}"
        if not isinstance(it, dict):
            raise PlanError(f"{where}: not an item")
        if it.get("type") != "SimpleItem":
            raise PlanError(f"{where}: {it.get('complexItemType', it.get('type'))!r} items (surveys, structure scans) "
                            "cannot be flown here: only simple items")
        cmd, frame, params = it.get("command"), it.get("frame"), it.get("params")
        if not isinstance(cmd, int) or cmd not in PLAN_COMMANDS:
            raise PlanError(f"{where}: command {cmd!r} cannot be flown here; known: "
                            + ", ".join(f"{k} {v}" for k, v in PLAN_COMMANDS.items()))
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{where}: params must be a list of 7 numbers")
        vals = tuple(float("nan") if v is None else v for v in params)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise PlanError(f"{where}: params must be numbers (or null)")
        if cmd in POSITION_COMMANDS:
            if frame not in FRAMES:
                raise PlanError(f"{where}: frame {frame!r}; positions must be MAV_FRAME_GLOBAL (0) or "
                                "MAV_FRAME_GLOBAL_RELATIVE_ALT (3)")
            lat, lon, alt = vals[4], vals[5], vals[6]
            if cmd != 21 and not all(math.isfinite(float(v)) for v in (lat, lon, alt)):
                raise PlanError(f"{where}: latitude, longitude and altitude must be finite")
            if math.isfinite(lat) and not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise PlanError(f"{where}: latitude {lat} / longitude {lon} out of range")
        out.append(PlanItem(i, cmd, int(frame) if isinstance(frame, int) else 2, tuple(float(v) for v in vals)))
    if not any(it.command == 22 for it in out):
        raise PlanError(f"{p}: the plan has no take-off item (NAV_TAKEOFF 22): a vehicle on the ground cannot start it")
    return out


ACROSS_DEG = (60.0, 120.0)
"""A pass flies across the heading (the radar looks to the side of its motion, as the synthetic
array needs): the leg's bearing is within this range of the waypoint's yaw [deg]."""


def _leg(a: PlanItem, b: PlanItem) -> tuple[float, float, float]:
    """Horizontal length [m], altitude change [m] and bearing [deg from north] from a to b (flat Earth)."""
    (la, oa, za), (lb, ob, zb) = a.lat_lon_alt, b.lat_lon_alt
    dn = math.radians(lb - la) * 6_371_000.0
    de = math.radians(ob - oa) * 6_371_000.0 * math.cos(math.radians(la))
    return math.hypot(dn, de), abs(zb - za), math.degrees(math.atan2(de, dn))


def pass_legs(items: list[PlanItem]) -> set[int]:
    """Sequence numbers of the waypoints that end a pass: a level leg of at least `MIN_LEG_M` from
    the previous waypoint, flown across the waypoint's yaw (`ACROSS_DEG`). The vehicle is on a
    pass while it flies to one of them."""
    legs, prev = set(), None
    for it in items:
        if it.command == 16:
            if prev is not None:
                h, dz, bearing = _leg(prev, it)
                yaw = it.params[3]
                off = abs((bearing - yaw + 180.0) % 360.0 - 180.0) if math.isfinite(yaw) else 0.0
                if h >= MIN_LEG_M and dz < LEVEL_LEG_M and ACROSS_DEG[0] <= off <= ACROSS_DEG[1]:
                    legs.add(it.seq)
            prev = it
        elif it.is_position:
            prev = it if it.command != 21 else None
    return legs


async def run_plan(drone, ctx, path: Path, items: list[PlanItem]) -> None:
    """Upload the plan with MAVSDK's importer, arm, fly it in AUTO.MISSION, wait for the disarm."""
    from missions.common import MissionError, arm_with_retries, first, land_and_disarm, wait_healthy, wait_until

    imported = await asyncio.wait_for(drone.mission_raw.import_qgroundcontrol_mission(str(path)), 30.0)
    raw = list(imported.mission_items)
    if len(raw) != len(items):
        raise MissionError(f"{path}: MAVSDK's importer made {len(raw)} items of the plan's {len(items)}")
    await wait_healthy(drone, ctx)
    await asyncio.wait_for(drone.mission_raw.upload_mission(raw), ctx.wall_timeout(10.0))
    progress = {"current": -1}

    async def follow() -> None:  # MAVSDK reports progress on change only: keep the newest
        async for pr in drone.mission_raw.subscribe_mission_progress():
            progress["current"] = int(pr.current)

    watcher = asyncio.create_task(follow())
    legs = pass_legs(items)
    land_seq = next((it.seq for it in items if it.command in (20, 21)), None)
    takeoff_seq = next(it.seq for it in items if it.command == 22)
    try:
        await arm_with_retries(drone, ctx)
        phase = ctx.begin("takeoff")
        seen = -1
        await asyncio.wait_for(drone.mission_raw.start_mission(), ctx.wall_timeout(5.0))
        budget_s = 60.0 + 30.0 * len(items)

        async def step() -> bool:
            nonlocal phase, seen
            cur = progress["current"]
            if cur != seen and not (phase is not None and phase.name == "land"):  # a landing ends at the disarm
                seen = cur
                if phase is not None and (phase.name != "takeoff" or cur > takeoff_seq):
                    ctx.end(phase)
                    phase = None
                if phase is None and land_seq is not None and cur >= land_seq:
                    phase = ctx.begin("land")
                elif phase is None and cur in legs:
                    phase = ctx.begin("pass", item=cur)
            if await drone.mission_raw.is_mission_finished():
                return True
            return land_seq is not None and cur >= land_seq and not await first(drone.telemetry.subscribe_armed(),
                                                                                10.0, "armed")

        await wait_until(step, ctx, budget_s, f"the plan {path.name} to finish")
        if phase is not None and phase.name != "land":
            ctx.end(phase)
            phase = None
    finally:
        watcher.cancel()
        await asyncio.gather(watcher, return_exceptions=True)
    if await first(drone.telemetry.subscribe_armed(), 10.0, "armed"):
        if phase is not None:
            ctx.end(phase)
        await land_and_disarm(drone, ctx, None)  # a plan that ends in the air: land where it is
    elif phase is not None:
        ctx.end(phase)


def load_plan(path: str | Path) -> types.ModuleType:
    """A mission module for the plan at ``path``: ``run(drone, ctx)``, ``DEFAULTS`` (none: a plan
    carries its own numbers), ``CHECKS`` (`missions.common.PLAN_CHECKS`). Raises `PlanError`."""
    from missions.common import PLAN_CHECKS

    p = Path(path).expanduser().resolve()
    items = read_plan(p)
    mod = types.ModuleType(f"uavsar_plan_{p.stem}", f"QGroundControl plan {p}")

    async def run(drone, ctx) -> None:
        await run_plan(drone, ctx, p, items)

    mod.run, mod.DEFAULTS, mod.CHECKS, mod.PLAN_PATH, mod.PLAN_ITEMS = run, {}, PLAN_CHECKS, p, items
    return mod
