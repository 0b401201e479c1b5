"""A 1.5 m square at 0.5 m/s and 1.5 m, heading fixed, then land: forward, left, back, right.

Forward and backward legs are where the IWR1843's Doppler sees the scene head-on, lateral legs
where the synthetic array may form.

Checks and limits: velocity MAE <= 0.05 m/s, altitude MAE <= 0.05 m, and the common stability checks.
"""

from __future__ import annotations

import math

from missions.common import STABILITY_CHECKS, Check, Drone, MissionContext, offboard_flight, standalone_main

DEFAULTS = {"altitude_m": 1.5, "side_m": 1.5, "speed_m_s": 0.5}

CHECKS = (
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    Check("autopilot altitude MAE", "odometry.altitude_mae_m", "<=", 0.05),
    *STABILITY_CHECKS,
)


async def run(drone: Drone, ctx: MissionContext) -> None:
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["altitude_m"]) as flight:
        yaw = math.radians(flight.yaw_deg)
        fwd = (math.cos(yaw), math.sin(yaw))
        left = (math.sin(yaw), -math.cos(yaw))
        n0, e0, d0 = flight.p
        s = p["side_m"]
        corners = [(fwd[0] * s, fwd[1] * s), (fwd[0] * s + left[0] * s, fwd[1] * s + left[1] * s), (left[0] * s, left[1] * s), (0.0, 0.0)]
        for dn, de in corners:
            ph = ctx.begin("leg")
            await flight.line((n0 + dn, e0 + de, d0), p["speed_m_s"], ramp_s=1.0)
            await flight.hold(1.0)
            ctx.end(ph)


def main() -> None:
    standalone_main(run, DEFAULTS, __doc__, CHECKS)


if __name__ == "__main__":
    main()
