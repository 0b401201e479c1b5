"""MAVLink face of the embedded autopilot: it looks like PX4 to the real MAVSDK client.

Choice: pure pymavlink (MAVLink 2, ``common`` dialect) on a UDP socket, no MAVSDK server plugins.
The facts found with mavsdk 4.1.0's servers decide it: ActionServer refuses HOLD and its
rejection goes out before any override (so ``action.hold()`` and ``offboard.stop()`` would fail),
it has no land handler, ``publish_sys_status`` cannot set the pre-arm bit that ``is_armable``
reads, ``publish_home`` mis-scales the altitude and the heartbeat says MAV_AUTOPILOT_GENERIC (so
MAVSDK would not decode PX4 flight modes). Everything those servers would carry is a few lines
of pymavlink; doing all of it here keeps one code path and PX4's semantics.

Link (as PX4 SITL's offboard link): the autopilot sends to ``udpout:HOST:PORT`` (default
``127.0.0.1:14540``) and answers on the same socket; the client listens with
``await mavsdk.add_any_connection("udpin://0.0.0.0:14540")``. ``udpin:0.0.0.0:PORT`` makes the
autopilot listen instead (the client then connects with ``udpout://127.0.0.1:PORT``).

Supported subset (system 1, component 1):

=================================  ===========================================================
sent                               HEARTBEAT (QUADROTOR, AUTOPILOT_PX4, PX4 custom modes) 2 Hz
                                   and on mode change; SYS_STATUS 2 Hz (gyro, accel, mag, baro,
                                   optical flow, range, AHRS and PRE-ARM bits: health = EKF
                                   healthy, pre-arm = arming would be accepted); EXTENDED_SYS_STATE
                                   5 Hz; ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
                                   ODOMETRY 25 Hz; GLOBAL_POSITION_INT, ALTITUDE 10 Hz;
                                   HOME_POSITION 1 Hz (once armed); MISSION_CURRENT 1 Hz,
                                   MISSION_ITEM_REACHED; AUTOPILOT_VERSION on request;
                                   COMMAND_ACK; PARAM_VALUE; MISSION_* replies; TIMESYNC replies
COMMAND_LONG / COMMAND_INT         COMPONENT_ARM_DISARM (400, force 21196), NAV_TAKEOFF (22,
                                   param7 AMSL or NaN = MIS_TAKEOFF_ALT), NAV_LAND (21),
                                   NAV_RETURN_TO_LAUNCH (20), DO_SET_MODE (176, PX4 main/sub),
                                   MISSION_START (300), DO_SET_MISSION_CURRENT (224),
                                   DO_CHANGE_SPEED (178), DO_REPOSITION (192), NAV_LOITER_UNLIM
                                   (17, = hold), SET_MESSAGE_INTERVAL (511), REQUEST_MESSAGE
                                   (512), REQUEST_AUTOPILOT_CAPABILITIES (520); others UNSUPPORTED
SET_POSITION_TARGET_LOCAL_NED      frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED;
                                   position, velocity, acceleration, yaw, yaw rate by type_mask
PARAM_*                            REQUEST_LIST, REQUEST_READ, SET (REAL32 and INT32, bytewise)
MISSION_*                          COUNT / REQUEST_INT / ITEM_INT upload, REQUEST_LIST download,
                                   CLEAR_ALL, SET_CURRENT; frames GLOBAL(_INT), GLOBAL_RELATIVE_ALT
                                   (_INT), LOCAL_NED; fence and rally lists accepted empty
=================================  ===========================================================

Time: every ``time_boot_ms`` / ``time_usec`` is *simulation* time, so the client sees the truth
about the simulated clock; the streams and the heartbeat run at wall-clock rates (MAVSDK's
connection timeout is wall-clock), and the commander's offboard timeout expires only when both
clocks have passed it. The I/O runs in its own thread, decoupled from the 250 Hz loop; every
call into the autopilot takes its lock. Commands are applied at once and acknowledged from the
thread; their effect starts at the next control step of the simulation.

MAVLink integer units (1e-7 deg, mm, cm/s, cdeg) appear only in the ``_to_*`` / ``_from_*``
helpers below.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
import threading
import time
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mav

from harness.autopilots.embedded.autopilot import EmbeddedAutopilot
from harness.autopilots.embedded.commander import CommandResult, FlightMode, LandedState, MissionCommand, MissionItem
from harness.autopilots.embedded.control import Setpoint
from harness.autopilots.embedded.ekf import euler_from_R, quat_to_R
from harness.world.frames import quat_xyzw_to_wxyz
from harness.world.vehicle import GeoOrigin

__all__ = ["MavlinkFaceError", "MavlinkFace", "attach_mavlink", "local_to_global", "global_to_local"]

log = logging.getLogger(__name__)

LOCKSTEP_MARKER = b"uavsar_ls"
"""``NAMED_VALUE_INT.name`` of the lockstep marker (:meth:`MavlinkFace.request_burst`)."""

PX4_VERSION = (1, 15, 0)
"""The PX4 release whose behaviour the face follows (AUTOPILOT_VERSION.flight_sw_version)."""


class MavlinkFaceError(ValueError):
    """Bad MAVLink face settings (URL)."""


# ----------------------------------------------------------------------------- unit helpers
def _to_e7(deg: float) -> int:
    return int(round(deg * 1e7))


def _from_e7(v: int) -> float:
    return v * 1e-7


def _to_mm(m: float) -> int:
    return int(round(m * 1000.0))


def _to_cm_s(m_s: float) -> int:
    return int(max(-32768, min(32767, round(m_s * 100.0))))


def _to_cdeg(rad: float) -> int:
    return int(round(math.degrees(rad) % 360.0 * 100.0))


def local_to_global(p_N: np.ndarray, origin: GeoOrigin) -> tuple[float, float, float]:
    """NED position [m] to (lat_deg, lon_deg, alt_m) with the origin's WGS84 radii (as the vehicle)."""
    lat = origin.lat_deg + math.degrees(p_N[0] / origin.meridian_radius_m)
    lon = origin.lon_deg + math.degrees(p_N[1] / origin.east_radius_m)
    return lat, lon, origin.alt_m - float(p_N[2])


def global_to_local(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin) -> np.ndarray:
    """(lat, lon, alt AMSL) to NED [m]; the inverse of :func:`local_to_global`."""
    return np.array([math.radians(lat_deg - origin.lat_deg) * origin.meridian_radius_m,
                     math.radians(lon_deg - origin.lon_deg) * origin.east_radius_m,
                     origin.alt_m - alt_m])


# ----------------------------------------------------------------------------- parameters
_PARAMS: dict[str, tuple[str, int]] = {
    # name: (commander attribute or CommanderParams field, MAV_PARAM_TYPE)
    "MIS_TAKEOFF_ALT": ("takeoff_alt_m", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_TKO_SPEED": ("takeoff_speed_m_s", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_LAND_SPEED": ("land_speed_m_s", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_CRUISE": ("cruise_speed_m_s", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_ACC_HOR": ("accel_m_s2", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_JERK_AUTO": ("jerk_m_s3", mav.MAV_PARAM_TYPE_REAL32),
    "NAV_ACC_RAD": ("acceptance_radius_m", mav.MAV_PARAM_TYPE_REAL32),
    "COM_OF_LOSS_T": ("offboard_timeout_s", mav.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_PRFLT": ("disarm_preflight_s", mav.MAV_PARAM_TYPE_REAL32),
    "COM_DISARM_LAND": ("disarm_land_s", mav.MAV_PARAM_TYPE_REAL32),
    "RTL_RETURN_ALT": ("rtl_min_alt_m", mav.MAV_PARAM_TYPE_REAL32),
    "MPC_XY_VEL_MAX": ("max_offboard_speed_m_s", mav.MAV_PARAM_TYPE_REAL32),
    "EKF2_OF_QMIN": ("ekf.flow_quality_min", mav.MAV_PARAM_TYPE_INT32),
    "EKF2_RNG_QLTY_T": ("ekf.range_quality_min", mav.MAV_PARAM_TYPE_INT32),
}
_PARAM_NAMES = list(_PARAMS)

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
_AIDING = mav.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | mav.MAV_SYS_STATUS_SENSOR_LASER_POSITION | mav.MAV_SYS_STATUS_AHRS
_PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK

_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


class _Udp:
    """A UDP endpoint as pymavlink's ``udpout`` / ``udpin``: one socket, replies to the peer."""

    def __init__(self, url: str) -> None:
        kind, _, addr = url.partition(":")
        host, _, port = addr.rpartition(":")
        if kind not in ("udpout", "udpin") or not host or not port.isdigit():
            raise MavlinkFaceError(f"MAVLink URL must be udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setblocking(False)
        if kind == "udpin":
            self.sock.bind((host, int(port)))
            self.peer: tuple[str, int] | None = None
        else:
            self.peer = (host, int(port))

    def write(self, buf: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(buf, self.peer)
            except OSError:
                pass  # nobody listening yet (ICMP port unreachable): keep streaming

    def read(self, timeout_s: float) -> list[bytes]:
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        out = []
        while r:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, ConnectionRefusedError, OSError):
                break
            if self.peer is None or self.peer != addr:
                self.peer = addr
            out.append(data)
        return out

    def close(self) -> None:
        self.sock.close()


class _MissionStore:
    """The raw MISSION_ITEM_INT list of the mission uploaded last (shared by an autopilot's faces)."""

    def __init__(self) -> None:
        self.raw: list = []


class MavlinkFace:
    """The MAVLink I/O thread of an :class:`EmbeddedAutopilot` (see the module docstring).

    Parameters
    ----------
    autopilot : EmbeddedAutopilot
    url : str
        ``udpout:HOST:PORT`` (default, PX4 SITL style) or ``udpin:HOST:PORT``.
    system_id, component_id : int
    stream_scale : float
        Multiplies every stream rate (wall-clock Hz).
    missions_of : MavlinkFace or None
        Another face of the same autopilot whose uploaded mission items this one shares (a second
        link, e.g. a ground station's: a plan uploaded on one is downloaded on the other, as on PX4).
    """

    def __init__(self, autopilot: "EmbeddedAutopilot", url: str = "udpout:127.0.0.1:14540",
                 system_id: int = 1, component_id: int = 1, stream_scale: float = 1.0,
                 missions_of: "MavlinkFace | None" = None) -> None:
        self.ap = autopilot
        self.url = url
        self._io = _Udp(url)
        self.mav = mav.MAVLink(self._io, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.origin: GeoOrigin = autopilot.params.origin
        s = float(stream_scale)
        self._periods = {
            "heartbeat": 0.5 / s, "sys_status": 0.5 / s, "ext_state": 0.2 / s, "attitude": 0.04 / s,
            "local": 0.04 / s, "odometry": 0.04 / s, "global": 0.1 / s, "altitude": 0.1 / s,
            "home": 1.0 / s, "mission_current": 1.0 / s,
        }
        self._next = {k: 0.0 for k in self._periods}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_mode: FlightMode | None = None
        self._last_armed: bool | None = None
        self._upload: list | None = None
        self._upload_count = 0
        self._upload_type = 0
        self._upload_deadline = 0.0
        self._missions = missions_of._missions if missions_of is not None else _MissionStore()
        self._reached_sent = 0
        self.received: dict[str, int] = {}
        self._burst_lock = threading.Lock()
        self._burst_requested = 0
        self._burst_sent = 0
        self._last_command: tuple | None = None  # ((sender, command, params), result) of the last COMMAND_LONG done

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Start the I/O thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mavlink-face", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self._io.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                for data in self._io.read(0.005):
                    try:
                        msgs = self.mav.parse_buffer(data) or []
                    except mav.MAVError:
                        continue
                    for m in msgs:
                        self._handle(m)
                with self._burst_lock:
                    burst = self._burst_requested
                if burst != self._burst_sent:
                    for k in self._next:  # every stream now, then the marker
                        self._next[k] = 0.0
                    self._streams(time.monotonic())
                    t_s = self.ap.odometry().t_s
                    t_ms = int(max(0.0, t_s if math.isfinite(t_s) else 0.0) * 1000.0)
                    self.mav.named_value_int_send(t_ms, LOCKSTEP_MARKER, burst)
                    self._burst_sent = burst
                else:
                    self._streams(time.monotonic())
            except Exception:  # keep the link alive whatever one message does
                log.exception("MAVLink face: error in the I/O loop")

    def request_burst(self) -> int:
        """Send every stream at once from the current state, then ``NAMED_VALUE_INT`` named
        ``LOCKSTEP_MARKER`` whose value is the returned number: a client that has seen it has
        seen all the telemetry of that state (one socket, one receiving thread: in order)."""
        with self._burst_lock:
            self._burst_requested = (self._burst_requested + 1) & 0x7FFFFFFF
            return self._burst_requested

    # ------------------------------------------------------------------ streams
    def _due(self, name: str, now: float) -> bool:
        if now >= self._next[name]:
            self._next[name] = max(self._next[name] + self._periods[name], now)
            return True
        return False

    def _streams(self, now: float) -> None:
        o = self.ap.odometry()
        t_ms = int(max(0.0, o.t_s if math.isfinite(o.t_s) else 0.0) * 1000.0)
        t_us = t_ms * 1000
        if o.mode is not self._last_mode or o.armed != self._last_armed:
            self._next["heartbeat"] = 0.0
            self._last_mode, self._last_armed = o.mode, o.armed
        if self._due("heartbeat", now):
            self._send_heartbeat(o)
        if self._due("sys_status", now):
            self._send_sys_status(o)
        if self._due("ext_state", now):
            self.mav.extended_sys_state_send(mav.MAV_VTOL_STATE_MC, int(o.landed_state))
        if not o.aligned:
            return
        R = quat_to_R(o.q_NB)
        roll, pitch, yaw = euler_from_R(R)
        if self._due("attitude", now):
            w = o.omega_B
            self.mav.attitude_send(t_ms, roll, pitch, yaw, w[0], w[1], w[2])
            self.mav.attitude_quaternion_send(t_ms, *quat_xyzw_to_wxyz(o.q_NB).tolist(), w[0], w[1], w[2])
        if self._due("local", now):
            p, v = o.p_N, o.v_N
            self.mav.local_position_ned_send(t_ms, p[0], p[1], p[2], v[0], v[1], v[2])
        if self._due("odometry", now):
            self._send_odometry(o, t_us, R)
        home_z = o.home_N[2] if o.home_N is not None else 0.0
        if self._due("global", now):
            lat, lon, alt = local_to_global(o.p_N, self.origin)
            self.mav.global_position_int_send(t_ms, _to_e7(lat), _to_e7(lon), _to_mm(alt), _to_mm(home_z - o.p_N[2]),
                                              _to_cm_s(o.v_N[0]), _to_cm_s(o.v_N[1]), _to_cm_s(o.v_N[2]), _to_cdeg(yaw))
        if self._due("altitude", now):
            alt = self.origin.alt_m - o.p_N[2]
            self.mav.altitude_send(t_us, alt, alt, alt, home_z - o.p_N[2], -o.p_N[2], float("nan"))
        if o.home_N is not None and self._due("home", now):
            self._send_home(o)
        if self._due("mission_current", now):
            self._send_mission_current()
        with self.ap.lock:
            reached = list(self.ap.commander.mission_reached)
        for seq in reached[self._reached_sent:]:
            self.mav.mission_item_reached_send(seq)
        self._reached_sent = len(reached)

    def _send_heartbeat(self, o) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if o.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if o.mode in (FlightMode.TAKEOFF, FlightMode.HOLD, FlightMode.MISSION, FlightMode.RTL, FlightMode.LAND):
            base |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif o.mode is FlightMode.OFFBOARD:
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if o.armed:
            status = mav.MAV_STATE_ACTIVE if o.healthy else mav.MAV_STATE_CRITICAL
        else:
            status = mav.MAV_STATE_STANDBY
        self.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, o.mode.custom_mode, status)

    def _prearm_ok(self, o) -> bool:
        return o.armed or (o.healthy and o.landed_state is LandedState.ON_GROUND)

    def _send_sys_status(self, o) -> None:
        present = _SENSORS | _AIDING | _PREARM
        health = _SENSORS
        if o.healthy:
            health |= mav.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW | mav.MAV_SYS_STATUS_AHRS
        if o.range_ok or (o.healthy and o.landed_state is LandedState.ON_GROUND):
            health |= mav.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        if self._prearm_ok(o):
            health |= _PREARM
        self.mav.sys_status_send(present, present, health, 200, 16000, -1, 100, 0, 0, 0, 0, 0, 0)

    def _send_odometry(self, o, t_us: int, R: np.ndarray) -> None:
        nan = float("nan")
        pc = [nan] * 21
        vc = [nan] * 21
        P = o.P
        # upper-triangular row-major 6x6: (x, y, z, roll, pitch, yaw) and (vx, vy, vz, ...)
        idx = [(i, j) for i in range(6) for j in range(i, 6)]
        for k, (i, j) in enumerate(idx):
            if i < 3 and j < 3:
                pc[k] = float(P[i, j])
                vB = R.T @ P[3:6, 3:6] @ R
                vc[k] = float(vB[i, j])
        v_B = R.T @ o.v_N
        w = o.omega_B
        self.mav.odometry_send(t_us, mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD, o.p_N[0], o.p_N[1], o.p_N[2],
                               quat_xyzw_to_wxyz(o.q_NB).tolist(), v_B[0], v_B[1], v_B[2], w[0], w[1], w[2], pc, vc,
                               0, mav.MAV_ESTIMATOR_TYPE_VIO, 100 if o.healthy else 0)

    def _send_home(self, o) -> None:
        h = o.home_N
        lat, lon, alt = local_to_global(h, self.origin)
        self.mav.home_position_send(_to_e7(lat), _to_e7(lon), _to_mm(alt), h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0],
                                    0.0, 0.0, 0.0, int(max(o.t_s, 0.0) * 1e6))

    def _send_mission_current(self) -> None:
        with self.ap.lock:
            c = self.ap.commander
            seq, total, finished = c.mission_current, len(c.mission), c.mission_finished
            active = c.mode is FlightMode.MISSION
        state = (mav.MISSION_STATE_NO_MISSION if total == 0 else mav.MISSION_STATE_COMPLETE if finished
                 else mav.MISSION_STATE_ACTIVE if active else mav.MISSION_STATE_NOT_STARTED)
        self.mav.mission_current_send(min(seq, max(total - 1, 0)), total, state)

    # ------------------------------------------------------------------ receive
    def _handle(self, m) -> None:
        name = m.get_type()
        self.received[name] = self.received.get(name, 0) + 1
        sysid = self.mav.srcSystem
        if hasattr(m, "target_system") and m.target_system not in (0, sysid):
            return
        h = getattr(self, f"_on_{name.lower()}", None)
        if h is not None:
            h(m)

    def _ack(self, m, result: int) -> None:
        self.mav.command_ack_send(m.command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent())

    def _on_command_long(self, m) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        key = (m.get_srcSystem(), m.get_srcComponent(), int(m.command), struct.pack("<7f", *p))  # NaN-safe
        if int(m.confirmation) > 0 and self._last_command is not None and self._last_command[0] == key:
            # a retransmission (MAVLink's ``confirmation`` counts them): its first copy was done,
            # only its acknowledgement was late or lost. Acknowledge it again; doing it again would
            # let the link's timing (a sender's wall-clock retry) change what the vehicle does
            self._ack(m, self._last_command[1])
            return
        result = self._command(m.command, p, None)
        self._last_command = (key, result)
        self._ack(m, result)

    def _on_command_int(self, m) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
        self._ack(m, self._command(m.command, p, m.frame))

    def _command(self, cmd: int, p: list, frame: int | None) -> int:
        ap = self.ap
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196.0) < 0.5
            return ap.arm(force) if p[0] > 0.5 else ap.disarm(force)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            alt = None
            o = ap.odometry()
            if math.isfinite(p[6]) and o.home_N is not None:
                alt = p[6] - (self.origin.alt_m - o.home_N[2])
            return ap.takeoff(alt)
        if cmd == mav.MAV_CMD_NAV_LAND:
            return ap.land()
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.return_to_launch()
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return ap.hold()
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return CommandResult.UNSUPPORTED
            try:
                mode = FlightMode.from_px4(int(p[1]), int(p[2]) if math.isfinite(p[2]) else 0)
            except ValueError:
                return CommandResult.UNSUPPORTED
            return ap.set_mode(mode)
        if cmd == mav.MAV_CMD_MISSION_START:
            return ap.set_mode(FlightMode.MISSION)
        if cmd == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            with ap.lock:
                return ap.commander.set_mission_current(int(p[0]))
        if cmd == mav.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                with ap.lock:
                    ap.commander._speed = float(p[1])
                return CommandResult.ACCEPTED
            return CommandResult.DENIED
        if cmd == mav.MAV_CMD_DO_REPOSITION:
            o = ap.odometry()
            lat = _from_e7(p[4]) if frame is not None else p[4]
            lon = _from_e7(p[5]) if frame is not None else p[5]
            if not (math.isfinite(lat) and math.isfinite(lon)) or not o.armed or o.home_N is None:
                return CommandResult.DENIED
            target = global_to_local(lat, lon, p[6] if math.isfinite(p[6]) else self.origin.alt_m - o.p_N[2], self.origin)
            if frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) and math.isfinite(p[6]):
                target[2] = o.home_N[2] - p[6]
            with ap.lock:
                ap.commander.hold()
                ap.commander._target = target
            return CommandResult.ACCEPTED
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return CommandResult.ACCEPTED
        if cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = int(p[0]) if cmd == mav.MAV_CMD_REQUEST_MESSAGE else mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._send_autopilot_version()
                return CommandResult.ACCEPTED
            if msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
                o = ap.odometry()
                if o.home_N is None:
                    return CommandResult.TEMPORARILY_REJECTED
                self._send_home(o)
                return CommandResult.ACCEPTED
            streams = {mav.MAVLINK_MSG_ID_HEARTBEAT: "heartbeat", mav.MAVLINK_MSG_ID_SYS_STATUS: "sys_status",
                       mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "ext_state", mav.MAVLINK_MSG_ID_ATTITUDE: "attitude",
                       mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "local", mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "global",
                       mav.MAVLINK_MSG_ID_ODOMETRY: "odometry", mav.MAVLINK_MSG_ID_MISSION_CURRENT: "mission_current"}
            if msg_id in streams:
                self._next[streams[msg_id]] = 0.0
                return CommandResult.ACCEPTED
            return CommandResult.UNSUPPORTED
        return CommandResult.UNSUPPORTED

    def _send_autopilot_version(self) -> None:
        a, b, c = PX4_VERSION
        sw = (a << 24) | (b << 16) | (c << 8) | 0xFF  # FIRMWARE_VERSION_TYPE_OFFICIAL
        self.mav.autopilot_version_send(_CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5541565341520001)

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.mav.timesync_send(int(time.monotonic() * 1e9), m.ts1)

    # ---- offboard
    def _on_set_position_target_local_ned(self, m) -> None:
        mask = m.type_mask
        ign = lambda bit: bool(mask & bit)  # noqa: E731
        nan = float("nan")
        o = self.ap.odometry()
        yaw = math.atan2(quat_to_R(o.q_NB)[1, 0], quat_to_R(o.q_NB)[0, 0]) if o.aligned else 0.0
        p = np.array([nan if ign(1) else m.x, nan if ign(2) else m.y, nan if ign(4) else m.z])
        v = np.array([nan if ign(8) else m.vx, nan if ign(16) else m.vy, nan if ign(32) else m.vz])
        a = np.array([nan if ign(64) else m.afx, nan if ign(128) else m.afy, nan if ign(256) else m.afz])
        frame = m.coordinate_frame
        if frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED, mav.MAV_FRAME_BODY_FRD):
            c, s = math.cos(yaw), math.sin(yaw)
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            v = Rz @ v
            a = Rz @ a
            if frame == mav.MAV_FRAME_BODY_OFFSET_NED:
                p = o.p_N + Rz @ p
        elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
            p = o.p_N + p
        elif frame != mav.MAV_FRAME_LOCAL_NED:
            return
        yaw_sp = nan if ign(1024) else float(m.yaw)
        yaw_rate = 0.0 if ign(2048) else float(m.yaw_rate)
        self.ap.set_offboard_setpoint(Setpoint.make(p_N=p, v_N=v, a_N=a, yaw_rad=yaw_sp, yaw_rate_rad_s=yaw_rate))

    # ---- parameters
    def _param_get(self, name: str) -> float:
        attr, _ = _PARAMS[name]
        c = self.ap.commander
        with self.ap.lock:
            if attr == "takeoff_alt_m":
                return float(c.takeoff_alt_m)
            if attr.startswith("ekf."):
                return float(getattr(self.ap.ekf.params, attr[4:]))
            return float(getattr(c.params, attr))

    def _param_set(self, name: str, value: float) -> None:
        attr, typ = _PARAMS[name]
        ap = self.ap
        with ap.lock:
            if attr == "takeoff_alt_m":
                ap.commander.takeoff_alt_m = float(value)
            elif attr.startswith("ekf."):
                ap.ekf.params = replace(ap.ekf.params, **{attr[4:]: int(value)})
            else:
                ap.commander.params = replace(ap.commander.params, **{attr: float(value)})
                if attr in ("accel_m_s2", "jerk_m_s3", "cruise_speed_m_s"):
                    sm = ap.commander.smoother
                    sm.a_max, sm.j_max = ap.commander.params.accel_m_s2, ap.commander.params.jerk_m_s3
                    sm.v_max = ap.commander.params.cruise_speed_m_s
                    ap.commander._speed = ap.commander.params.cruise_speed_m_s

    @staticmethod
    def _encode(value: float, typ: int) -> float:
        if typ == mav.MAV_PARAM_TYPE_INT32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    @staticmethod
    def _decode(value: float, typ: int) -> float:
        if typ == mav.MAV_PARAM_TYPE_INT32:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return float(value)

    def _send_param(self, name: str) -> None:
        _, typ = _PARAMS[name]
        self.mav.param_value_send(name.encode(), self._encode(self._param_get(name), typ), typ,
                                  len(_PARAM_NAMES), _PARAM_NAMES.index(name))

    def _on_param_request_list(self, m) -> None:
        for name in _PARAM_NAMES:
            self._send_param(name)

    def _on_param_request_read(self, m) -> None:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        if m.param_index >= 0 and m.param_index < len(_PARAM_NAMES) and not name:
            name = _PARAM_NAMES[m.param_index]
        if name in _PARAMS:
            self._send_param(name)

    def _on_param_set(self, m) -> None:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        if name not in _PARAMS:
            return  # PX4 ignores unknown parameters (the client times out)
        _, typ = _PARAMS[name]
        try:
            self._param_set(name, self._decode(m.param_value, typ))
        except (ValueError, TypeError) as e:
            log.warning("PARAM_SET %s refused: %s", name, e)
        self._send_param(name)

    # ---- missions
    def _on_mission_count(self, m) -> None:
        if m.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), mav.MAV_MISSION_ACCEPTED, m.mission_type)
            return
        self._upload = []
        self._upload_count = int(m.count)
        self._upload_type = m.mission_type
        if self._upload_count == 0:
            self._finish_upload(m)
            return
        self.mav.mission_request_int_send(m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type)

    def _on_mission_item_int(self, m) -> None:
        if self._upload is None:
            return
        if m.seq != len(self._upload):
            self.mav.mission_request_int_send(m.get_srcSystem(), m.get_srcComponent(), len(self._upload), self._upload_type)
            return
        self._upload.append(m)
        if len(self._upload) < self._upload_count:
            self.mav.mission_request_int_send(m.get_srcSystem(), m.get_srcComponent(), len(self._upload), self._upload_type)
        else:
            self._finish_upload(m)

    def _finish_upload(self, m) -> None:
        raw = self._upload or []
        self._upload = None
        try:
            items = [self._to_item(r) for r in raw]
        except (ValueError, TypeError) as e:
            log.warning("mission refused: %s", e)
            self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), mav.MAV_MISSION_UNSUPPORTED, 0)
            return
        self._missions.raw = raw
        with self.ap.lock:
            self.ap.commander.upload_mission(items)
        self._reached_sent = 0
        self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), mav.MAV_MISSION_ACCEPTED, 0)

    def _to_item(self, r) -> MissionItem:
        """MISSION_ITEM_INT to a local-frame :class:`MissionItem` (lat/lon with the EKF origin)."""
        nan = float("nan")
        o = self.ap.odometry()
        home_z = o.home_N[2] if o.home_N is not None else o.p_N[2]
        f = r.frame
        if f in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                 mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            if r.x == 0 and r.y == 0:
                n = e = nan
            else:
                n, e, _ = global_to_local(_from_e7(r.x), _from_e7(r.y), 0.0, self.origin)
            if f in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                d = home_z - r.z
            else:
                d = self.origin.alt_m - r.z
            p = (n, e, d)
        elif f in (mav.MAV_FRAME_LOCAL_NED,):
            p = (r.x * 1e-4, r.y * 1e-4, r.z)
        elif f == mav.MAV_FRAME_MISSION:
            p = (nan, nan, nan)
        else:
            raise ValueError(f"mission frame {f} unsupported")
        cmd = int(r.command)
        if cmd not in set(int(c) for c in MissionCommand):
            raise ValueError(f"mission command {cmd} unsupported")
        c = MissionCommand(cmd)
        hold = float(r.param1) if c in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_TIME) and math.isfinite(r.param1) else 0.0
        acc = float(r.param2) if c is MissionCommand.NAV_WAYPOINT and r.param2 > 0 else nan
        speed = float(r.param2) if c is MissionCommand.DO_CHANGE_SPEED else nan
        yaw = math.radians(r.param4) if c in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_TAKEOFF) and math.isfinite(r.param4) else nan
        return MissionItem(c, p, max(hold, 0.0), acc, speed, yaw)

    def _on_mission_request_list(self, m) -> None:
        n = len(self._missions.raw) if m.mission_type == mav.MAV_MISSION_TYPE_MISSION else 0
        self.mav.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), n, m.mission_type)

    def _on_mission_request_int(self, m) -> None:
        if m.mission_type != mav.MAV_MISSION_TYPE_MISSION or m.seq >= len(self._missions.raw):
            self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)
            return
        r = self._missions.raw[m.seq]
        with self.ap.lock:
            cur = self.ap.commander.mission_current
        self.mav.mission_item_int_send(m.get_srcSystem(), m.get_srcComponent(), r.seq, r.frame, r.command,
                                       int(r.seq == cur), r.autocontinue, r.param1, r.param2, r.param3, r.param4,
                                       r.x, r.y, r.z, 0)

    _on_mission_request = _on_mission_request_int

    def _on_mission_ack(self, m) -> None:
        pass

    def _on_mission_clear_all(self, m) -> None:
        if m.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self._missions.raw = []
            with self.ap.lock:
                self.ap.commander.upload_mission([])
        self.mav.mission_ack_send(m.get_srcSystem(), m.get_srcComponent(), mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _on_mission_set_current(self, m) -> None:
        with self.ap.lock:
            self.ap.commander.set_mission_current(int(m.seq))
        self._send_mission_current()


def attach_mavlink(ap: EmbeddedAutopilot, url: str = "udpout:127.0.0.1:14540", **kwargs) -> MavlinkFace:
    """Start a MAVLink face for ``ap`` and attach it (``ap.face``; ``ap.close()`` stops it); returns it."""
    face = MavlinkFace(ap, url=url, **kwargs)
    face.start()
    ap.face = face
    return face
