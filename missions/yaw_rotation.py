"""Yaw rotation at hover: turn 90 deg left, back, 90 deg right, back, at 20 deg/s, then land.

Pure rotation is what the flow's gyro integrals must cancel (PX4's sign convention: rotation
alone gives integrated_x == integrated_xgyro); the scene sweeps across the front radar.

Checks and limits: horizontal drift <= 0.5 m (`HOLD_DRIFT_LIMIT_M`), velocity MAE <= 0.05 m/s, and the common stability checks.
"""

from __future__ import annotations

from missions.common import (
    HOLD_DRIFT_LIMIT_M,
    STABILITY_CHECKS,
    Check,
    Drone,
    MissionContext,
    offboard_flight,
    standalone_main,
)

DEFAULTS = {"altitude_m": 1.5, "angle_deg": 90.0, "rate_deg_s": 20.0}

CHECKS = (
    Check("horizontal drift over the rotation", "stability.hold_drift_m", "<=", HOLD_DRIFT_LIMIT_M),
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    *STABILITY_CHECKS,
)


async def run(drone: Drone, ctx: MissionContext) -> None:
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["altitude_m"]) as flight:
        yaw0 = flight.yaw_deg
        ph = ctx.begin("hold", kind="yaw_rotation")
        for target in (yaw0 - p["angle_deg"], yaw0, yaw0 + p["angle_deg"], yaw0):
            start = flight.yaw_deg
            dur = abs(target - start) / p["rate_deg_s"]
            t0 = ctx.now()
            while ctx.now() - t0 < dur:
                flight.yaw_deg = start + (target - start) * (ctx.now() - t0) / dur
                await flight.hold(0.05)
            flight.yaw_deg = target
            await flight.hold(2.0)
        ctx.end(ph)


def main() -> None:
    standalone_main(run, DEFAULTS, __doc__, CHECKS)


if __name__ == "__main__":
    main()
