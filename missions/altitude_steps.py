"""Altitude steps: 1.0, 1.5, 2.0, 1.5 m with holds, then land.

Exercises the altimeter's ground tracker through climbs and descents (the floor return moves
across range bins; the tracker's gate follows the climb rate).

Checks and limits: altitude MAE <= 0.05 m, velocity MAE <= 0.05 m/s, and the common stability checks.
"""

from __future__ import annotations

from missions.common import STABILITY_CHECKS, Check, Drone, MissionContext, offboard_flight, standalone_main

DEFAULTS = {"first_m": 1.0, "step_m": 0.5, "steps": 3, "hold_s": 5.0, "climb_m_s": 0.4}

CHECKS = (
    Check("autopilot altitude MAE", "odometry.altitude_mae_m", "<=", 0.05),
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    *STABILITY_CHECKS,
)


async def run(drone: Drone, ctx: MissionContext) -> None:
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["first_m"]) as flight:
        n, e, _ = flight.p
        heights = [p["first_m"] + p["step_m"] * (i + 1) for i in range(int(p["steps"]) - 1)]
        heights.append(p["first_m"] + p["step_m"])
        for h in heights:
            ph = ctx.begin("step", altitude_m=h)
            await flight.line((n, e, -h), p["climb_m_s"], ramp_s=1.0)
            await flight.hold(p["hold_s"])
            ctx.end(ph)


def main() -> None:
    standalone_main(run, DEFAULTS, __doc__, CHECKS)


if __name__ == "__main__":
    main()
