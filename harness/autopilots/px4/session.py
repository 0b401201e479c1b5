"""One PX4 SITL session as flights and log replays both run it: the instance's ports, the
airframe parameters, the run directory, the MAVSDK system that is ours, ekf2's ODOMETRY recorded on
the lockstep clock, and the teardown in order.

Only *our* PX4 is listened to: PX4 SITL's system id is ``1 + instance`` (rcS sets ``MAV_SYS_ID``),
and every other MAVLink system that shows up on the offboard port is ignored with a warning; an
ODOMETRY sample whose stamp is not within a second of the simulation clock at reception, or goes
backwards, is dropped and counted (:class:`OdometryStats`).
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from harness.autopilots.mavsdk_calls import drain_call_executor
from harness.world.sim import Simulation

log = logging.getLogger(__name__)


MAV_FRAME_BODY_FRD = 12
PX4_SYS_ID_BASE = 1
"""PX4 SITL's MAVLink system id is ``PX4_SYS_ID_BASE + instance`` (rcS: ``MAV_SYS_ID $((px4_instance+1))``)."""
ODOMETRY_STAMP_WINDOW_S = (-1.0, 0.1)
"""An ODOMETRY ``time_usec`` must lie within this window of the simulation clock at reception
(ekf2 stamps the output predictor's IMU sample: a few ms old, never ahead by more than one step
plus the lockstep pipeline); anything else is from another vehicle or stale."""


class FlightError(RuntimeError):
    """A PX4 run (a flight or a log replay) could not be completed; ``result`` holds what was recorded
    up to the failure (a flight's ``FlightResult``)."""

    def __init__(self, msg: str, result: object | None = None) -> None:
        super().__init__(msg)
        self.result = result


@dataclass
class OdometryStats:
    """What the ODOMETRY recorder kept and dropped."""

    received: int = 0
    kept: int = 0
    dropped_out_of_window: int = 0
    dropped_backwards: int = 0


async def record_odometry(telemetry, rows: list, clock: Callable[[], float] | None = None,
                           stats: OdometryStats | None = None) -> None:
    """Append ``(t_s, p_N (3), v_N (3), q_xyzw (4))`` per ODOMETRY sample.

    ``t_s`` is ``time_usec`` (ekf2's sample time on PX4's lockstep clock = simulation time). With
    ``clock`` (the simulation clock), a sample whose stamp is outside ``ODOMETRY_STAMP_WINDOW_S``
    of the clock at reception, or not after the previous one, is dropped and counted in ``stats``.
    """
    stats = stats if stats is not None else OdometryStats()
    t_last = -math.inf
    async for od in telemetry.subscribe_odometry():
        stats.received += 1
        t_s = od.time_usec * 1e-6
        if clock is not None:
            t_rx = float(clock())
            lo, hi = ODOMETRY_STAMP_WINDOW_S
            if not (t_rx + lo <= t_s <= t_rx + hi):
                stats.dropped_out_of_window += 1
                if stats.dropped_out_of_window in (1, 10, 100):
                    log.warning("ODOMETRY stamped %.3f s received at simulation time %.3f s: dropped (%d so far)",
                                t_s, t_rx, stats.dropped_out_of_window)
                continue
        if t_s <= t_last:
            stats.dropped_backwards += 1
            continue
        t_last = t_s
        v = np.array([od.velocity_body.x_m_s, od.velocity_body.y_m_s, od.velocity_body.z_m_s], float)
        q = od.q
        if int(od.child_frame_id) == MAV_FRAME_BODY_FRD and all(math.isfinite(x) for x in (q.w, q.x, q.y, q.z)):
            v = Rotation.from_quat([q.x, q.y, q.z, q.w]).apply(v)
        p = (od.position_body.x_m, od.position_body.y_m, od.position_body.z_m)
        rows.append((t_s, *p, *v, q.x, q.y, q.z, q.w))
        stats.kept += 1


async def our_autopilot(sdk, sys_id: int, loop_thread: threading.Thread, timeout_s: float = 60.0):
    """The MAVSDK ``System`` with MAVLink system id ``sys_id`` (our PX4), ignoring any other.

    ``first_autopilot`` would hand back whichever vehicle spoke first on the port; another flight
    sending to the same UDP port (same instance) would then be flown and recorded instead."""
    deadline = time.monotonic() + timeout_s
    warned: set[int] = set()
    while True:
        raise_if_dead(loop_thread)
        for s in await sdk.get_systems():
            sid = int(await s.get_system_id())
            if sid == sys_id and await s.has_autopilot():
                return s
            if sid not in warned and sid != 0:
                warned.add(sid)
                log.warning("ignoring MAVLink system %d on the offboard port (ours is %d): another vehicle "
                            "sends to this port; fly on a free instance", sid, sys_id)
        if time.monotonic() > deadline:
            raise FlightError(f"PX4 (MAVLink system {sys_id}) did not show up on the MAVSDK link within "
                              f"{timeout_s:.0f} s" + (f" (only systems {sorted(warned)} did)" if warned else ""))
        await asyncio.sleep(0.1)


def check_instance_ports(instance: int) -> None:
    """Raise ``PortInUseError`` if a UDP port of PX4 ``instance`` is taken (another flight there)."""
    from harness.autopilots.px4.bridge import PortInUseError
    from harness.autopilots.px4.discover import check_ports

    taken = [f"{name} {p['proto']} {p['port']}" for name, p in check_ports(instance).items()
             if not p["free"] and p["proto"] == "udp"]
    if taken:
        raise PortInUseError(f"PX4 instance {instance}: port(s) taken ({', '.join(taken)}): another flight or PX4 "
                             f"uses this instance; choose a free one (`uavsar px4 doctor --instance N`)")


def hover_params(sim: Simulation) -> tuple[tuple[str, float], ...]:
    """PX4 parameters that describe the simulated airframe.

    * ``MPC_THR_HOVER`` = its hover throttle ``sqrt(m g0 / T_max)`` (``VehicleParams.hover_throttle``,
      0.59), clipped to PX4's range 0.1..0.8;
    * ``EKF2_MIN_RNG`` = the body origin's height at rest (``VehicleParams.rest_height_m``, ~0.12 m):
      ekf2 fuses it as the landed height above ground when the range finder has no valid reading
      (the emulated down radar's floor echo is inside its minimum range) without adding the
      sensor's lever arm ``EKF2_RNG_POS_Z``, while a valid range in flight gets it; the sensor's
      own landed distance (0.06 m) would put the landed estimate 0.06 m low against the flown one.
      The landed flow keeps the parameter file's value (the sensor's distance).
    """
    p = sim.vehicle.params
    return (("MPC_THR_HOVER", round(float(np.clip(p.hover_throttle, 0.1, 0.8)), 3)),
            ("EKF2_MIN_RNG", round(float(p.rest_height_m), 3)))


EKF2_PREDICT_S = 0.010
"""ekf2's filter update period (``EKF2_PREDICT_US`` default): it places an EV sample a further half
of it back (``setExtVisionData``), which ``EKF2_EV_DELAY`` must not count twice."""


def ev_velocity_params(sim: Simulation) -> tuple[tuple[str, float], ...]:
    """PX4 parameters for the front radar's velocity as external vision (``--radar-aiding velocity``;
    docs/px4.md "External-vision velocity"): :func:`ev_velocity_param_set` for the front mount
    and the frame's age when the bridge sends it. The down range stays the height reference."""
    return ev_velocity_param_set(sim.config.front_mount.p_BR_B, sim.radar_age_at_send_s)


def ev_velocity_param_set(p_BR_B_m, age_at_send_s: float) -> tuple[tuple[str, float], ...]:
    """EV velocity only, the solver's covariance governing (``EKF2_EVV_NOISE`` at its 0.01 m/s
    minimum), a 5-sigma gate as the flow's, the radar's lever arm ``p_BR_B_m`` (body FRD [m];
    ekf2 removes ``omega x EKF2_EV_POS``), the measurement's age when PX4 receives it
    ``age_at_send_s`` less the half filter period ekf2 adds itself as ``EKF2_EV_DELAY``, and no
    optical flow (the same radar must not be fused twice). Flights and field-log replays share it."""
    p = np.asarray(p_BR_B_m, float)
    delay_ms = 1e3 * (float(age_at_send_s) - 0.5 * EKF2_PREDICT_S)
    return (("EKF2_EV_CTRL", 4), ("EKF2_EV_NOISE_MD", 0), ("EKF2_EVV_NOISE", 0.01), ("EKF2_EVV_GATE", 5.0),
            ("EKF2_EV_QMIN", 1), ("EKF2_EV_POS_X", round(float(p[0]), 4)), ("EKF2_EV_POS_Y", round(float(p[1]), 4)),
            ("EKF2_EV_POS_Z", round(float(p[2]), 4)), ("EKF2_EV_DELAY", round(delay_ms, 1)), ("EKF2_OF_CTRL", 0))


ONBOARD_PORT_BASE = 14280
"""PX4 SITL's onboard payload link listens on UDP 14280 + instance (``px4-rc.mavlink``)."""
ORIGIN_RESEND_S = 1.0
"""Wall seconds between SET_GPS_GLOBAL_ORIGIN attempts until PX4 confirms the origin."""


class OriginSender:
    """SET_GPS_GLOBAL_ORIGIN on PX4's onboard link, resent until GPS_GLOBAL_ORIGIN confirms it (pymavlink)."""

    def __init__(self, instance: int, sys_id: int, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ONBOARD_PORT_BASE + instance}",
                                               source_system=245, source_component=190)
        self.sys_id = sys_id
        self.lat_e7, self.lon_e7, self.alt_mm = round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1e3)
        self.sent = 0
        self.confirmed_at_s: float | None = None
        self._next = 0.0

    def poll(self, t_vehicle_s: float) -> None:
        """Read what PX4 sent back; send again if due and not confirmed."""
        while (m := self.conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "GPS_GLOBAL_ORIGIN" and abs(m.latitude - self.lat_e7) <= 1 \
                    and abs(m.longitude - self.lon_e7) <= 1 and self.confirmed_at_s is None:
                self.confirmed_at_s = t_vehicle_s
                log.info("PX4 took the EKF origin (%.7f, %.7f, %.1f m) at t=%.1f s", self.lat_e7 * 1e-7,
                         self.lon_e7 * 1e-7, self.alt_mm * 1e-3, t_vehicle_s)
        now = time.monotonic()
        if self.confirmed_at_s is None and now >= self._next:
            self.conn.mav.set_gps_global_origin_send(self.sys_id, self.lat_e7, self.lon_e7, self.alt_mm,
                                                     int(t_vehicle_s * 1e6))
            self.sent += 1
            self._next = now + ORIGIN_RESEND_S

    def close(self) -> None:
        self.conn.close()


def default_run_dir(root: Path | str = "runs") -> Path:
    """``runs/px4-<YYYYmmdd-HHMMSS>``: a fresh directory name for one PX4 run."""
    return Path(root) / f"px4-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


async def tear_down(tasks, thread: threading.Thread, join_timeout_s: float, sdk, runner, bridge,
                    executor=None) -> None:
    """End a lockstep run in order, whatever state it is in: cancel and await the asyncio
    ``tasks`` (their cancellation is all they can raise now), let the blocking MAVSDK calls still
    running in ``executor`` return (`drain_call_executor`), stop and join the lockstep ``thread``,
    destroy the MAVSDK server, stop PX4 (``runner`` may be None), close the bridge."""
    for t in tasks:
        t.cancel()
    for t in tasks:
        try:
            await t
        except BaseException:  # noqa: BLE001, S110 - a cancelled task's exit, nothing to keep
            pass
    if executor is not None:
        await drain_call_executor(executor)
    thread.stop_event.set()
    if thread.is_alive():
        thread.join(timeout=join_timeout_s)
    if sdk is not None:
        sdk.destroy()
    if runner is not None:
        runner.stop()
    bridge.close()


def raise_if_dead(loop_thread: threading.Thread) -> None:
    """Raise what a lockstep thread (one with ``error`` and ``stop_event``) died of, or FlightError if it ended unasked."""
    if loop_thread.error is not None:
        raise loop_thread.error
    if loop_thread.ident is not None and not loop_thread.is_alive() and not loop_thread.stop_event.is_set():
        raise FlightError("lockstep loop ended unexpectedly")


async def set_rate(coro) -> None:
    try:
        await asyncio.wait_for(coro, 10.0)
    except Exception as e:  # noqa: BLE001 - a missing rate is not fatal: PX4 streams odometry anyway
        log.warning("could not set a telemetry rate: %s", e)
