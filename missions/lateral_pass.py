"""The paper's flights: take off to 1.5 m, left-right lateral passes facing the scene, land.

Passes run across the vehicle's heading at a commanded 0.5 m/s over 2.5 m with raised-cosine
(jerk-limited) ramps and a short hold at each end, so the synthetic-array gate sees settled
constant-velocity legs. The report's acceptance rate is counted over the ``pass`` phases and,
separately, over their ``settled`` (constant-speed) parts.

Checks and limits (``CHECKS``): synthetic-array acceptance over the passes >= 0.5, autopilot
velocity MAE against truth <= 0.05 m/s, altitude MAE <= 0.05 m, the common stability checks,
and, where the U-Net's checkpoint exists, the point clouds of the accepted windows within a mean
MHD of 0.5 m of the lidar points the radar lights (the shipped model scores 0.33 on the dataset's
unseen scenes, p90 of a scan 0.43; a window placed with a wrong velocity or a broken imaging
chain scores 1 m and more).
"""

from __future__ import annotations

import math

from missions.common import STABILITY_CHECKS, Check, Drone, MissionContext, offboard_flight, standalone_main

DEFAULTS = {"altitude_m": 1.5, "speed_m_s": 0.5, "leg_m": 2.5, "passes": 4, "ramp_s": 1.0, "end_hold_s": 1.0}

CHECKS = (
    Check("synthetic-array acceptance over the passes", "sar.acceptance_rate", ">=", 0.5),
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    Check("autopilot altitude MAE", "odometry.altitude_mae_m", "<=", 0.05),
    Check("point-cloud MHD against the lit lidar", "imaging.pointcloud.mhd_mean_m_vs_visible_lidar", "<=", 0.5, when_present=True),
    *STABILITY_CHECKS,
)


async def run(drone: Drone, ctx: MissionContext) -> None:
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["altitude_m"]) as flight:
        yaw = math.radians(flight.yaw_deg)
        left_N = (math.sin(yaw), -math.cos(yaw), 0.0)  # body left in NED for heading yaw
        n0, e0, d0 = flight.p
        half = p["leg_m"] / 2
        # move to the right end of the line first, then pass left and right
        start = (n0 - left_N[0] * half, e0 - left_N[1] * half, d0)
        await flight.line(start, p["speed_m_s"], ramp_s=p["ramp_s"])
        await flight.hold(p["end_hold_s"])
        for i in range(int(p["passes"])):
            sign = 1.0 if i % 2 == 0 else -1.0
            target = (n0 + sign * left_N[0] * half, e0 + sign * left_N[1] * half, d0)
            speed, ramp = p["speed_m_s"], p["ramp_s"]
            cruise_s = max(0.0, (p["leg_m"] - speed * ramp) / speed)
            ph = ctx.begin("pass", direction="left" if sign > 0 else "right", speed_m_s=speed)
            settled = (ph.t_start_s + ramp, ph.t_start_s + ramp + cruise_s)
            await flight.line(target, speed, ramp_s=ramp)
            ctx.end(ph)
            ph.info["settled_s"] = settled
            await flight.hold(p["end_hold_s"])
        await flight.line((n0, e0, d0), p["speed_m_s"], ramp_s=p["ramp_s"])
        await flight.hold(1.0)


def main() -> None:
    standalone_main(run, DEFAULTS, __doc__, CHECKS)


if __name__ == "__main__":
    main()
