"""Offboard velocity control in the style of MAVSDK's example ``offboard_velocity_ned.py`` (the native
asyncio API of mavsdk 4; no uavsar import): connect, wait for a local position, arm, send a first
setpoint, start offboard, climb, fly north and back, stop offboard, land, wait for the disarm.

    python mavsdk_offboard_velocity.py --url udpin://0.0.0.0:14540
"""

import argparse
import asyncio
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def run(url: str) -> int:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(url)
    print("Waiting for drone to connect...", flush=True)
    system = await sdk.first_autopilot(timeout_s=60.0)
    if system is None:
        print("no autopilot", file=sys.stderr)
        return 1
    action, offboard, telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)
    try:
        print("Waiting for drone to have a local position estimate...", flush=True)
        async for health in telemetry.subscribe_health():
            if health.is_local_position_ok:
                print("-- Local position estimate OK", flush=True)
                break
        async for heading in telemetry.subscribe_heading():
            yaw_deg = heading.heading_deg
            break
        print("-- Arming", flush=True)
        for _ in range(30):
            try:
                await action.arm()
                break
            except ActionError as error:
                print(f"arming refused ({error}); again in 1 s", flush=True)
                await asyncio.sleep(1.0)
        print("-- Setting initial setpoint", flush=True)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, yaw_deg))
        print("-- Starting offboard", flush=True)
        try:
            await offboard.start()
        except OffboardError as error:
            print(f"Starting offboard mode failed: {error}", file=sys.stderr)
            await action.disarm()
            return 1
        print("-- Go up 0.5 m/s", flush=True)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.5, yaw_deg))
        await asyncio.sleep(3.5)
        print("-- Hold", flush=True)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, yaw_deg))
        await asyncio.sleep(3.0)
        print("-- Go north 0.5 m/s", flush=True)
        await offboard.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, yaw_deg))
        await asyncio.sleep(3.0)
        print("-- Go south 0.5 m/s", flush=True)
        await offboard.set_velocity_ned(VelocityNedYaw(-0.5, 0.0, 0.0, yaw_deg))
        await asyncio.sleep(3.0)
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, yaw_deg))
        await asyncio.sleep(2.0)
        print("-- Stopping offboard", flush=True)
        try:
            await offboard.stop()
        except OffboardError as error:
            print(f"Stopping offboard mode failed: {error}", file=sys.stderr)
        print("-- Landing", flush=True)
        await action.land()
        async for armed in telemetry.subscribe_armed():
            if not armed:
                print("-- Landed and disarmed", flush=True)
                return 0
        return 1
    finally:
        sdk.destroy()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", default="udpin://0.0.0.0:14540")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args()
    return asyncio.run(asyncio.wait_for(run(args.url), args.timeout))


if __name__ == "__main__":
    sys.exit(main())
