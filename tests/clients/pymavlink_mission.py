"""A plain pymavlink client, as a user would write one (no uavsar import): heartbeat, wait for the
pre-arm checks, upload take-off / four waypoints (the speed changed after the first) / land with the MAVLink mission protocol, arm,
AUTO.MISSION, wait for the landing and the disarm. Exit 0 when the vehicle landed and disarmed.

    python pymavlink_mission.py --url udpin:0.0.0.0:14540
"""

import argparse
import math
import sys
import time

from pymavlink import mavutil

ALT_M = 1.5
SQUARE_NE_M = [(-1.0, 1.5), (1.0, 1.5), (1.0, 0.5), (-1.0, 0.5)]  # four waypoints inside the lab
LAND_NE_M = (0.0, 1.0)
YAW_DEG = 90.0
SPEED_M_S = 0.5
EARTH_R_M = 6378137.0


def offset(lat_deg, lon_deg, north_m, east_m):
    lat = lat_deg + math.degrees(north_m / EARTH_R_M)
    lon = lon_deg + math.degrees(east_m / (EARTH_R_M * math.cos(math.radians(lat_deg))))
    return lat, lon


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", default="udpin:0.0.0.0:14540")
    ap.add_argument("--timeout", type=float, default=600.0, help="wall seconds for the whole flight")
    args = ap.parse_args()
    deadline = time.monotonic() + args.timeout
    m = mavutil.mavlink_connection(args.url, source_system=245, source_component=190)
    hb = m.wait_heartbeat(timeout=60)
    if hb is None:
        print("no heartbeat", file=sys.stderr)
        return 1
    print(f"heartbeat from system {m.target_system}", flush=True)
    # the pre-arm checks and a position, as QGroundControl waits for them
    pos = None
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["SYS_STATUS", "GLOBAL_POSITION_INT"], blocking=True, timeout=1)
        if msg is None:
            continue
        if msg.get_type() == "GLOBAL_POSITION_INT":
            pos = (msg.lat * 1e-7, msg.lon * 1e-7)
        elif pos is not None and msg.onboard_control_sensors_health & mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK:
            break
    lat0, lon0 = pos
    print(f"ready at {lat0:.7f}, {lon0:.7f}", flush=True)
    M = mavutil.mavlink
    items = [(M.MAV_CMD_NAV_TAKEOFF, 0.0, (lat0, lon0), ALT_M)]
    items += [(M.MAV_CMD_NAV_WAYPOINT, 1.0, offset(lat0, lon0, *SQUARE_NE_M[0]), ALT_M)]
    items += [(M.MAV_CMD_DO_CHANGE_SPEED, 1.0, (0.0, 0.0), SPEED_M_S)]  # the legs at the synthetic array's speed
    items += [(M.MAV_CMD_NAV_WAYPOINT, 1.0, offset(lat0, lon0, n, e), ALT_M) for n, e in SQUARE_NE_M[1:]]
    items += [(M.MAV_CMD_NAV_LAND, 0.0, offset(lat0, lon0, *LAND_NE_M), 0.0)]
    m.mav.mission_count_send(m.target_system, m.target_component, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=5)
        if msg is None:
            print("mission upload: no answer", file=sys.stderr)
            return 1
        if msg.get_type() == "MISSION_ACK":
            if msg.type != M.MAV_MISSION_ACCEPTED:
                print(f"mission refused: {msg.type}", file=sys.stderr)
                return 1
            break
        cmd, p1, (lat, lon), alt = items[msg.seq]
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:  # param1 speed type (1: ground speed), param2 the speed
            m.mav.mission_item_int_send(m.target_system, m.target_component, msg.seq, M.MAV_FRAME_MISSION, cmd,
                                        0, 1, p1, alt, -1.0, 0.0, 0, 0, 0.0, M.MAV_MISSION_TYPE_MISSION)
            continue
        m.mav.mission_item_int_send(m.target_system, m.target_component, msg.seq,
                                    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, int(msg.seq == 0), 1,
                                    p1, 0.0, 0.0, YAW_DEG, int(lat * 1e7), int(lon * 1e7), alt,
                                    M.MAV_MISSION_TYPE_MISSION)
    print("mission uploaded", flush=True)
    armed = False
    while not armed and time.monotonic() < deadline:
        m.mav.command_long_send(m.target_system, m.target_component, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                1, 0, 0, 0, 0, 0, 0)
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
        armed = ack is not None and ack.command == M.MAV_CMD_COMPONENT_ARM_DISARM and ack.result == M.MAV_RESULT_ACCEPTED
    # AUTO.MISSION: PX4 custom main mode 4 (AUTO), sub mode 4 (MISSION)
    m.mav.command_long_send(m.target_system, m.target_component, M.MAV_CMD_DO_SET_MODE, 0,
                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4, 0, 0, 0, 0)
    print("armed, AUTO.MISSION", flush=True)
    in_air = False
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["EXTENDED_SYS_STATE", "HEARTBEAT", "MISSION_ITEM_REACHED"], blocking=True, timeout=1)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "MISSION_ITEM_REACHED":
            print(f"reached item {msg.seq}", flush=True)
        elif t == "EXTENDED_SYS_STATE" and msg.landed_state == M.MAV_LANDED_STATE_IN_AIR:
            in_air = True
        elif t == "HEARTBEAT" and in_air and not msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            print("landed and disarmed", flush=True)
            return 0
    print("timed out", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
