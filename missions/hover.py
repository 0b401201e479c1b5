"""Take off to 1.5 m, hold for 30 s, land.

The hover is where Doppler ego-velocity degenerates (every radial velocity is within the Doppler
resolution): the zero-velocity detector must keep the autopilot's velocity honest.

Checks and limits: horizontal drift over the hold <= 0.5 m (`HOLD_DRIFT_LIMIT_M`), velocity MAE <= 0.05 m/s, altitude
MAE <= 0.05 m, and the common stability checks.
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

DEFAULTS = {"altitude_m": 1.5, "hold_s": 30.0}

CHECKS = (
    Check("horizontal drift over the hold", "stability.hold_drift_m", "<=", HOLD_DRIFT_LIMIT_M),
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    Check("autopilot altitude MAE", "odometry.altitude_mae_m", "<=", 0.05),
    *STABILITY_CHECKS,
)


async def run(drone: Drone, ctx: MissionContext) -> None:
    p = {**DEFAULTS, **ctx.params}
    async with offboard_flight(drone, ctx, p["altitude_m"]) as flight:
        ph = ctx.begin("hold")
        await flight.hold(p["hold_s"])
        ctx.end(ph)


def main() -> None:
    standalone_main(run, DEFAULTS, __doc__, CHECKS)


if __name__ == "__main__":
    main()
