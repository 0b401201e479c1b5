"""A QGroundControl plan flown with MAVSDK's own importer (the native asyncio API of mavsdk 4; no
uavsar import): ``mission_raw.import_qgroundcontrol_mission``, ``upload_mission``, arm,
``start_mission``, wait until the mission is finished and the vehicle disarmed.

    python mavsdk_plan.py PLAN --url udpin://0.0.0.0:14540
"""

import argparse
import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def run(url: str, plan: str) -> int:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(url)
    system = await sdk.first_autopilot(timeout_s=60.0)
    if system is None:
        print("no autopilot", file=sys.stderr)
        return 1
    action, mission_raw, telemetry = ActionAsync(system), MissionRawAsync(system), TelemetryAsync(system)
    try:
        imported = await mission_raw.import_qgroundcontrol_mission(plan)
        print(f"-- {len(imported.mission_items)} items imported", flush=True)
        async for health in telemetry.subscribe_health():
            if health.is_local_position_ok:
                break
        await mission_raw.upload_mission(imported.mission_items)
        print("-- Uploaded; arming", flush=True)
        for _ in range(30):
            try:
                await action.arm()
                break
            except ActionError as error:
                print(f"arming refused ({error}); again in 1 s", flush=True)
                await asyncio.sleep(1.0)
        await mission_raw.start_mission()
        print("-- Mission started", flush=True)
        async for progress in mission_raw.subscribe_mission_progress():
            print(f"-- progress {progress.current}/{progress.total}", flush=True)
            if progress.current >= progress.total:
                break
        async for armed in telemetry.subscribe_armed():
            if not armed:
                print("-- Landed and disarmed", flush=True)
                return 0
        return 1
    finally:
        sdk.destroy()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("plan")
    ap.add_argument("--url", default="udpin://0.0.0.0:14540")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args()
    return asyncio.run(asyncio.wait_for(run(args.url, args.plan), args.timeout))


if __name__ == "__main__":
    sys.exit(main())
