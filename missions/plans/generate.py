"""Make the example plans of this folder from local coordinates (``python -m missions.plans.generate``).

``lab_lateral.plan``: the ``lab`` scene's lateral pass as waypoints. Take off to 1.5 m at the
start (the local NED origin, facing the far wall: heading 90 deg, east), fly 1.5 m towards the
wall to the right end of the scene's pass line (world x = 1.5 m, y = -1.5 m), slow to 0.5 m/s,
then four passes of 3 m across the heading (north and back), facing the wall all along
(waypoint yaw 90 deg), holding 1 s at each end; return to the start line and land there.

Positions are latitude and longitude around the embedded autopilot's geodetic origin
(``harness.world.vehicle.GeoOrigin``, PX4 SITL's default home), with the same WGS84 radii the
autopilots use to place them. ``tests/test_plans.py`` checks that the shipped file is what this
script writes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ALT_M = 1.5
YAW_DEG = 90.0
SPEED_M_S = 0.5
HOLD_S = 1.0
ACCEPT_M = 0.1
PASS_EAST_M = 1.5
PASS_HALF_M = 1.5
PASSES = 4


def _item(seq: int, command: int, params: list, frame: int = 3) -> dict:
    return {"AMSLAltAboveTerrain": None, "Altitude": params[6], "AltitudeMode": 1, "autoContinue": True,
            "command": command, "doJumpId": seq + 1, "frame": frame, "params": params, "type": "SimpleItem"}


def lab_lateral() -> dict:
    from harness.autopilots.embedded.mavlink_face import local_to_global
    from harness.world.vehicle import GeoOrigin

    o = GeoOrigin()

    def ll(n: float, e: float) -> tuple[float, float]:
        lat, lon, _ = local_to_global((n, e, -ALT_M), o)
        return round(lat, 9), round(lon, 9)

    items = []
    lat0, lon0 = ll(0.0, 0.0)
    items.append(_item(len(items), 22, [0, 0, 0, YAW_DEG, lat0, lon0, ALT_M]))  # NAV_TAKEOFF
    right = ll(-PASS_HALF_M, PASS_EAST_M)
    left = ll(PASS_HALF_M, PASS_EAST_M)
    items.append(_item(len(items), 16, [HOLD_S, ACCEPT_M, 0, YAW_DEG, *right, ALT_M]))  # to the right end
    items.append(_item(len(items), 178, [1, SPEED_M_S, -1, 0, 0, 0, 0], frame=2))  # DO_CHANGE_SPEED
    for i in range(PASSES):
        end = left if i % 2 == 0 else right
        items.append(_item(len(items), 16, [HOLD_S, ACCEPT_M, 0, YAW_DEG, *end, ALT_M]))
    items.append(_item(len(items), 16, [HOLD_S, ACCEPT_M, 0, YAW_DEG, *ll(0.0, PASS_EAST_M), ALT_M]))
    items.append(_item(len(items), 21, [0, 0, 0, YAW_DEG, *ll(0.0, PASS_EAST_M), 0.0]))  # NAV_LAND
    return {"fileType": "Plan", "groundStation": "uavsar", "version": 1,
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2},
            "mission": {"cruiseSpeed": SPEED_M_S, "firmwareType": 12, "hoverSpeed": SPEED_M_S, "vehicleType": 2,
                        "globalPlanAltitudeMode": 1, "version": 2, "items": items,
                        "plannedHomePosition": [lat0, lon0, o.alt_m]}}


PLANS = {"lab_lateral.plan": lab_lateral}


def text_of(name: str) -> str:
    return json.dumps(PLANS[name](), indent=4) + "\n"


def main() -> int:
    for name in PLANS:
        (HERE / name).write_text(text_of(name))
        print(f"wrote {HERE / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
