"""What every mission script shares: the connected drone, the mission context, robust waits.

A mission is ``async def run(drone: Drone, ctx: MissionContext)`` plus a ``main()`` that flies it
alone against any MAVLink vehicle (``--url``). The harness builds the context with the
simulation's clock, so waits are in vehicle time whether the simulation runs slower or faster
than real time; alone, the clock is the wall clock.

Every wait is bounded (``asyncio.wait_for`` or a deadline in vehicle time), telemetry tasks are
cancelled on the way out, and logging is used, not print.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable

log = logging.getLogger("missions")


class MissionError(RuntimeError):
    """A mission step failed or timed out; the message says which and why."""


@dataclass(frozen=True)
class Check:
    """A check a mission asks of its flight: ``value <op> limit`` on a named report figure.

    ``figure`` is a dotted path into the report (``sar.acceptance_rate``, ``odometry.velocity_mae_m_s``).
    """

    name: str
    figure: str
    op: str
    limit: float
    when_present: bool = False
    """The check applies only where its figure exists (the point clouds need the U-Net's checkpoint):
    an absent figure is reported as skipped, not failed."""

    def __post_init__(self) -> None:
        if self.op not in ("<=", ">=", "<", ">", "=="):
            raise ValueError(f"check {self.name}: unknown operator {self.op!r}")

    def passed(self, value: float | None) -> bool:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        return {
            "<=": value <= self.limit,
            ">=": value >= self.limit,
            "<": value < self.limit,
            ">": value > self.limit,
            "==": value == self.limit,
        }[self.op]


HOLD_DRIFT_LIMIT_M = 0.5
"""Horizontal drift of the true position over a hold (hover, yaw rotation) [m]. GPS-denied, the
position is dead-reckoned from radar velocity: a residual velocity bias of 0.01-0.015 m/s over a
30 s hold is 0.3-0.45 m. Measured on the embedded backend, lab scene with its walker: 0.08-0.32 m
over 12 yaw rotations (seeds 1-4, machine loaded), 0.04 m with truth-aided flow."""

STABILITY_CHECKS: tuple[Check, ...] = (
    Check("max tilt", "stability.max_tilt_deg", "<=", 25.0),
    Check("no ground contact in flight", "stability.ground_contacts_in_flight", "==", 0),
    # truth against the commanded setpoints: GPS-denied, the autopilot's position is dead-reckoned
    # from radar flow, so this includes the estimate's drift (about 1 cm/s of velocity error over a
    # 40-60 s flight is 0.4-0.6 m); a controller or estimator that diverges shows up as metres
    Check("horizontal tracking RMS", "stability.horizontal_rms_m", "<=", 0.50),
    Check("vertical tracking RMS", "stability.vertical_rms_m", "<=", 0.20),
    Check("landed and disarmed", "stability.landed", "==", 1),
)

DEFAULT_CHECKS: tuple[Check, ...] = (
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    *STABILITY_CHECKS,
)
"""The checks of a user's mission file that defines no ``CHECKS``: the stability checks and the
autopilot's velocity against truth (0.05 m/s, as the built-in hover and box missions)."""

PLAN_CHECKS: tuple[Check, ...] = (
    Check("synthetic-array acceptance over the straight legs", "sar.acceptance_rate", ">=", 0.5, when_present=True),
    Check("autopilot velocity MAE", "odometry.velocity_mae_m_s", "<=", 0.05),
    *(c for c in STABILITY_CHECKS if "tracking" not in c.name),
)
"""The checks of a QGroundControl plan (``missions.plan``): the synthetic-array acceptance over its
level legs flown across the heading (as ``lateral_pass``: 0.5; absent when the plan has none), the
autopilot's velocity, and the stability checks but tracking: a plan's waypoints have no times, and
the setpoints between them are the autopilot's own, so there is no commanded trajectory to track."""


@dataclass
class Phase:
    name: str
    t_start_s: float
    t_end_s: float = float("nan")
    info: dict = field(default_factory=dict)


@dataclass
class MissionContext:
    """What a mission may use besides the drone.

    ``clock`` gives vehicle time [s]; ``params`` the mission's parameters (defaults merged with
    the user's overrides); ``phases`` records named phases in vehicle time for the report
    (``pass``: a lateral pass, ``settled``: its constant-speed part, ``hold``, ...);
    ``setpoints`` records the commanded trajectory for tracking errors.
    """

    params: dict[str, Any] = field(default_factory=dict)
    clock: Callable[[], float] = time.monotonic
    speed_factor: float = 1.0
    """Vehicle seconds per wall second (estimated by the harness); scales wall-clock timeouts."""
    phases: list[Phase] = field(default_factory=list)
    setpoints: list[tuple[float, tuple[float, float, float], tuple[float, float, float]]] = field(default_factory=list)
    log: logging.Logger = log
    advance: Callable[[float], Awaitable[None]] | None = None
    """Lockstep (the embedded backend): the vehicle clock stands still until the mission waits;
    ``await advance(s)`` runs ``s`` of vehicle time and returns when the telemetry of the new
    state has reached MAVSDK. None: the clock runs by itself (PX4, a real vehicle)."""
    tick_s: float = 0.05
    """Vehicle time between the setpoint updates of a moving target, in lockstep."""
    watched_clock: bool = False
    """The vehicle clock is a simulation's that the harness drives and watches (PX4 SITL through
    the lockstep HIL bridge: a clock that stands still is the harness's stall error, a flight too
    long its vehicle-time limit). Waits are then bounded by vehicle time alone, as in lockstep:
    a wall-clock bound would make a loaded host end a flight that a quiet one completes (a landing
    given 40 s of vehicle time was cut after 6 s, at a real-time factor of 0.15)."""
    expected_setpoint: tuple | None = None
    """``(p_N, v_N, yaw_deg)`` last sent by the offboard flight: in lockstep the vehicle clock
    waits for the autopilot to hold it (None: nothing to wait for)."""

    def now(self) -> float:
        return float(self.clock())

    def record_setpoint(self, p: tuple, v: tuple) -> None:
        """Record the setpoint in force now (replacing one recorded at this same time)."""
        t = self.now()
        if self.setpoints and self.setpoints[-1][0] == t:
            self.setpoints[-1] = (t, p, v)
        else:
            self.setpoints.append((t, p, v))

    @property
    def lockstep(self) -> bool:
        return self.advance is not None

    async def wait(self, vehicle_s: float, wall_s: float) -> None:
        """One poll step: ``vehicle_s`` of vehicle time in lockstep, else ``wall_s`` of wall time."""
        if self.advance is not None:
            await self.advance(vehicle_s)
        else:
            await asyncio.sleep(wall_s)

    async def sleep(self, seconds: float, poll_s: float = 0.02) -> None:
        """Sleep ``seconds`` of vehicle time."""
        if self.advance is not None:
            await self.advance(seconds)
            return
        t_end = self.now() + seconds
        wall_limit = math.inf if self.watched_clock else \
            time.monotonic() + max(10.0, 5.0 * seconds / max(self.speed_factor, 0.05) + 10.0)
        while self.now() < t_end:
            if time.monotonic() > wall_limit:
                raise MissionError(f"vehicle clock stalled: {seconds:.1f} s of vehicle time did not pass")
            await asyncio.sleep(poll_s)

    def begin(self, name: str, **info) -> Phase:
        ph = Phase(name, self.now(), info=dict(info))
        self.phases.append(ph)
        return ph

    def end(self, phase: Phase) -> None:
        phase.t_end_s = self.now()

    def wall_timeout(self, vehicle_s: float) -> float:
        """A wall-clock timeout for something that takes ``vehicle_s`` of vehicle time, with margin."""
        return 10.0 + 3.0 * vehicle_s / max(self.speed_factor, 0.05)


class Drone:
    """A connected vehicle: the MAVSDK plugins a mission uses, on the native asyncio API."""

    def __init__(self, system) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self.system = system
        self.action = ActionAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.offboard = OffboardAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.param = ParamAsync(system)


async def connect(url: str, timeout_s: float = 30.0):
    """Connect the real MAVSDK client to ``url``; returns ``(mavsdk, drone)``. Destroy ``mavsdk`` after."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await sdk.add_any_connection(url)
    system = await sdk.first_autopilot(timeout_s=timeout_s)
    if system is None:
        sdk.destroy()
        raise MissionError(f"no autopilot answered on {url} within {timeout_s:.0f} s")
    return sdk, Drone(system)


async def first(agen, timeout_s: float, what: str):
    """The first item of a telemetry stream, within ``timeout_s`` wall seconds."""

    async def get():
        async for item in agen:
            return item
        raise MissionError(f"{what}: stream ended")

    try:
        return await asyncio.wait_for(get(), timeout_s)
    except asyncio.TimeoutError:
        raise MissionError(f"{what}: nothing within {timeout_s:.0f} s") from None


async def wait_until(pred: Callable[[], Awaitable[bool]], ctx: MissionContext, vehicle_s: float, what: str, poll_s: float = 0.1) -> None:
    """Poll ``pred`` until true, for at most ``vehicle_s`` of vehicle time (and a wall-clock bound,
    except in lockstep or on a ``watched_clock``: there the vehicle clock alone decides, and the
    harness ends a run whose clock stands still)."""
    t_end = ctx.now() + vehicle_s
    wall_end = math.inf if ctx.lockstep or ctx.watched_clock else time.monotonic() + ctx.wall_timeout(vehicle_s)
    while True:
        if await pred():
            return
        if ctx.now() > t_end or time.monotonic() > wall_end:
            raise MissionError(f"timed out after {vehicle_s:.0f} s (vehicle time) waiting for {what}")
        await ctx.wait(poll_s, poll_s)


async def wait_healthy(drone: Drone, ctx: MissionContext, vehicle_s: float = 120.0, settle_s: float = 2.0,
                       max_speed_m_s: float = 0.1, max_height_change_m: float = 0.02,
                       max_heading_change_deg: float = 10.0) -> None:
    """Wait until the vehicle reports a local position and its estimate has settled.

    Not ``is_armable``: a GPS-denied PX4 reports it False until OFFBOARD is active, even when it
    is ready; arming itself is retried (:func:`arm_with_retries`).

    ``is_local_position_ok`` alone comes too early: PX4's ekf2 reports it ~1 s after boot, while
    its height still converges onto the range finder (it read +1 m, below the floor) and before
    the heading is aligned to the magnetometer (it read 0 deg for a vehicle facing 90 deg). A
    take-off planned from those numbers starts its climb setpoint under the floor and yaws the
    vehicle round by the alignment jump. So also wait until, over the last ``settle_s`` of
    vehicle time, the reported speed stays below ``max_speed_m_s``, the height within
    ``max_height_change_m`` and the heading within ``max_heading_change_deg`` (a landed vehicle
    is at rest; the estimate must say so). That window is recorded as the phase ``preflight``
    (from its start to the return): the estimate's reference before take-off.
    """

    async def ok() -> bool:
        h = await first(drone.telemetry.subscribe_health(), 10.0, "health")
        return bool(h.is_local_position_ok)

    await wait_until(ok, ctx, vehicle_s, "a local position estimate")
    samples: list[tuple[float, float, float, float]] = []  # (t_s, down_m, speed_m_s, yaw_deg)
    sigma = {"speed": 0.0, "down": 0.0}  # the estimator's own, from its ODOMETRY covariances
    # a vehicle the harness did not build (PX4 SIH, a real one: no harness clock) is judged against what
    # its estimator reports; the harness's own flights keep the bounds made for their radar estimate
    own_vehicle = ctx.lockstep or ctx.watched_clock

    async def follow_sigma() -> None:
        async for od in drone.telemetry.subscribe_odometry():
            s = estimator_sigmas(od)
            sigma.update(speed=s["speed"], down=s["down"])

    sigma_task = None if own_vehicle else asyncio.create_task(follow_sigma())

    async def settled() -> bool:
        pv = await first(drone.telemetry.subscribe_position_velocity_ned(), 10.0, "position_velocity_ned")
        yaw = await heading_deg(drone)
        v = pv.velocity
        t = ctx.now()
        samples.append((t, pv.position.down_m, math.sqrt(v.north_m_s ** 2 + v.east_m_s ** 2 + v.down_m_s ** 2), yaw))
        # keep the newest sample at or before the window's start, so the window spans settle_s
        # however sparse the samples are in vehicle time (a fast simulation and slow telemetry
        # polls can space them further apart than settle_s)
        while len(samples) > 1 and samples[1][0] <= t - settle_s:
            samples.pop(0)
        if len(samples) < 2 or t - samples[0][0] < 0.9 * settle_s:
            return False
        downs = [s[1] for s in samples]
        yaw0 = samples[0][3]
        dyaw = [abs((s[3] - yaw0 + 180.0) % 360.0 - 180.0) for s in samples]
        # the estimator's own uncertainty widens the speed and height bounds (3 sigma): a GNSS-aided
        # height wanders by centimetres in 2 s where the radar's does not. Not the heading's: ekf2's
        # yaw sigma is largest before the alignment this waits for
        return (max(s[2] for s in samples) < max(max_speed_m_s, 3.0 * sigma["speed"])
                and max(downs) - min(downs) < max(max_height_change_m, 3.0 * sigma["down"])
                and max(dyaw) < max_heading_change_deg)

    try:
        await wait_until(settled, ctx, vehicle_s, "the estimate to settle (at rest, steady height and heading)")
    finally:
        if sigma_task is not None:
            sigma_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await sigma_task
    ph = Phase("preflight", samples[0][0], info={"settle_s": settle_s})
    ctx.phases.append(ph)
    ctx.end(ph)
    ctx.log.info("estimate settled at t=%.1f s", ctx.now())


def estimator_sigmas(od) -> dict[str, float]:
    """The standard deviations an ODOMETRY reports (MAVSDK ``Odometry``): speed (the largest velocity
    axis), down position and yaw [deg]; 0 for what it leaves unknown (NaN or no covariance). The
    covariances are the 21-element upper triangles of MAVLink (diagonals at 0, 6, 11, 15, 18, 20)."""
    def diag(cov, k: int) -> float:
        m = list(getattr(cov, "covariance_matrix", []) or [])
        v = float(m[k]) if len(m) > k else float("nan")
        return math.sqrt(v) if math.isfinite(v) and v > 0 else 0.0

    vel, pose = getattr(od, "velocity_covariance", None), getattr(od, "pose_covariance", None)
    return {"speed": max(diag(vel, 0), diag(vel, 6), diag(vel, 11)), "down": diag(pose, 11),
            "yaw_deg": math.degrees(diag(pose, 20))}


async def request_streams(drone: Drone, rate_hz: float = 20.0) -> None:
    """Ask for the telemetry a mission reads, at ``rate_hz`` (what an autopilot streams by default on a
    link differs: PX4 SIH's onboard link sent no ATTITUDE). A refusal is logged, not fatal."""
    t = drone.telemetry
    for name, call in (("position_velocity_ned", t.set_rate_position_velocity_ned), ("attitude_euler", t.set_rate_attitude_euler),
                       ("odometry", t.set_rate_odometry), ("landed_state", t.set_rate_landed_state)):
        try:
            await asyncio.wait_for(call(rate_hz), 10.0)
        except Exception as exc:  # noqa: BLE001 - MAVSDK's TelemetryError or a timeout: the stream may still come
            log.warning("telemetry rate of %s not set: %s", name, exc)


async def arm_with_retries(drone: Drone, ctx: MissionContext, vehicle_s: float = 60.0, every_s: float = 1.0) -> None:
    """Arm, retrying while the autopilot refuses (pre-flight checks settling), up to ``vehicle_s``."""
    from mavsdk.asyncio.plugins.action import ActionError

    t_end = ctx.now() + vehicle_s
    last: object = None
    while ctx.now() < t_end:
        try:
            await asyncio.wait_for(drone.action.arm(), ctx.wall_timeout(5.0))
            # trust the vehicle's own word, not the command's acknowledgement
            armed = await first(drone.telemetry.subscribe_armed(), 10.0, "armed")
            if armed:
                ctx.log.info("armed at t=%.1f s", ctx.now())
                return
            last = "acknowledged but not armed"
        except (ActionError, asyncio.TimeoutError) as exc:
            last = exc
        await ctx.sleep(every_s)
    raise MissionError(f"arming refused for {vehicle_s:.0f} s of vehicle time: {last}")


async def ned_position(drone: Drone) -> tuple[float, float, float]:
    pv = await first(drone.telemetry.subscribe_position_velocity_ned(), 10.0, "position_velocity_ned")
    return pv.position.north_m, pv.position.east_m, pv.position.down_m


async def heading_deg(drone: Drone) -> float:
    """The vehicle's heading [deg]: from ATTITUDE, else from the ODOMETRY quaternion (PX4 SIH's onboard
    link streams no ATTITUDE, and a rate asked for it was acknowledged but never sent)."""
    try:
        att = await first(drone.telemetry.subscribe_attitude_euler(), 3.0, "attitude")
        return float(att.yaw_deg)
    except MissionError:
        od = await first(drone.telemetry.subscribe_odometry(), 10.0, "attitude or odometry")
        q = od.q
        return math.degrees(math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))


def smooth_step(u: float) -> float:
    """Raised-cosine ramp 0 -> 1 on ``u`` in [0, 1] (continuous velocity and acceleration at the ends)."""
    u = min(max(u, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * u)


class OffboardFlight:
    """Streams position + velocity setpoints in NED at a fixed wall rate while a mission runs.

    The stream keeps the autopilot's offboard timeout fed; the mission moves the target with
    :meth:`line` (jerk-limited raised-cosine profiles) and :meth:`hold` in vehicle time.

    In lockstep (``ctx.lockstep``) there is no stream of our own: each change of the target is
    sent once, before the vehicle clock moves on (``ctx.expected_setpoint`` makes the harness
    wait until the autopilot holds it), and MAVSDK's offboard plugin repeats the last setpoint
    on its own (20 Hz) for the autopilot's timeout; a second sender could deliver an older value
    after the newer one.
    """

    def __init__(self, drone: Drone, ctx: MissionContext, yaw_deg: float, rate_hz: float = 20.0) -> None:
        self.drone, self.ctx, self.yaw_deg, self.rate_hz = drone, ctx, yaw_deg, rate_hz
        self.p = (0.0, 0.0, 0.0)
        self.v = (0.0, 0.0, 0.0)
        self._task: asyncio.Task | None = None
        self._error: BaseException | None = None

    async def _send(self) -> None:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw, VelocityNedYaw

        await self.drone.offboard.set_position_velocity_ned(
            PositionNedYaw(*self.p, self.yaw_deg), VelocityNedYaw(*self.v, self.yaw_deg)
        )

    async def _stream(self) -> None:
        try:
            while True:
                await self._send()
                self.ctx.setpoints.append((self.ctx.now(), self.p, self.v))
                await asyncio.sleep(1.0 / self.rate_hz)
        except asyncio.CancelledError:
            raise
        except BaseException as exc:  # keep it for the mission to raise
            self._error = exc

    async def _push(self) -> None:
        """Lockstep: send the current target now and record it (the stream does neither)."""
        await self._send()
        self.ctx.expected_setpoint = (self.p, self.v, self.yaw_deg)
        self.ctx.record_setpoint(self.p, self.v)

    async def start(self, p_start: tuple[float, float, float]) -> None:
        self.p, self.v = p_start, (0.0, 0.0, 0.0)
        await self._send()
        await asyncio.wait_for(self.drone.offboard.start(), 15.0)
        if self.ctx.lockstep:
            await self._push()
        else:
            self._task = asyncio.create_task(self._stream())

    async def stop(self) -> None:
        self.ctx.expected_setpoint = None
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
            self._task = None

    def _check(self) -> None:
        if self._error is not None:
            raise MissionError(f"offboard setpoint stream failed: {self._error}")

    async def line(self, p_to: tuple[float, float, float], speed_m_s: float, ramp_s: float = 1.5) -> None:
        """Move the target from the current setpoint to ``p_to`` with a trapezoid-like profile whose
        ramps are raised cosines of ``ramp_s`` (acceleration continuous), cruising at ``speed_m_s``."""
        p0 = self.p
        d = [b - a for a, b in zip(p0, p_to)]
        L = math.sqrt(sum(x * x for x in d))
        if L < 1e-6:
            return
        u = [x / L for x in d]
        # distance covered during one raised-cosine ramp of duration T at cruise V is V T / 2
        ramp_s = min(ramp_s, L / speed_m_s)
        cruise_s = max(0.0, (L - speed_m_s * ramp_s) / speed_m_s)
        total = 2 * ramp_s + cruise_s if cruise_s > 0 else 2 * ramp_s
        vmax = L / (ramp_s + cruise_s)
        t0 = self.ctx.now()
        while True:
            self._check()
            t = self.ctx.now() - t0
            if t >= total:
                break
            if t < ramp_s:  # accelerate: v = V smooth_step(t / T)
                v = vmax * smooth_step(t / ramp_s)
                s = vmax * (t / 2 - ramp_s / (2 * math.pi) * math.sin(math.pi * t / ramp_s))
            elif t < ramp_s + cruise_s:
                v = vmax
                s = vmax * ramp_s / 2 + vmax * (t - ramp_s)
            else:
                tau = t - ramp_s - cruise_s
                v = vmax * (1 - smooth_step(tau / ramp_s))
                s = vmax * ramp_s / 2 + vmax * cruise_s + vmax * (tau / 2 + ramp_s / (2 * math.pi) * math.sin(math.pi * tau / ramp_s))
            self.p = tuple(a + ui * s for a, ui in zip(p0, u))
            self.v = tuple(ui * v for ui in u)
            if self.ctx.lockstep:
                await self._push()
            await self.ctx.wait(self.ctx.tick_s, 0.01)
        self.p, self.v = p_to, (0.0, 0.0, 0.0)
        if self.ctx.lockstep:
            await self._push()

    async def hold(self, seconds: float) -> None:
        self.v = (0.0, 0.0, 0.0)
        if self.ctx.lockstep:
            await self._push()
            await self.ctx.sleep(seconds)
            return
        t_end = self.ctx.now() + seconds
        while self.ctx.now() < t_end:
            self._check()
            await asyncio.sleep(0.02)


async def takeoff_offboard(drone: Drone, ctx: MissionContext, altitude_m: float, climb_m_s: float = 0.5,
                           tolerance_m: float = 0.15, settle_s: float = 20.0) -> OffboardFlight:
    """Wait for health, start offboard at the current position, arm, climb to ``altitude_m``.

    Offboard control arms on local position alone (PX4 needs no EKF origin for it), which keeps the
    mission GPS-denied end to end.

    The climb setpoint moves at ``climb_m_s``, but the vehicle follows it late: PX4 spools up
    (``COM_SPOOLUP_TIME`` 1 s), ramps the thrust from zero over ``MPC_TKO_RAMP_T`` (3 s) before it
    lifts off, and its hover-thrust estimate only takes over ~2 s into the air. So after the
    setpoint arrives, hold it for 2 s and then until the reported height is within
    ``tolerance_m`` of ``altitude_m`` (at most ``settle_s`` of vehicle time); only then is the
    take-off done. A vehicle that does not get there fails with the height it reports.
    """
    await wait_healthy(drone, ctx)
    n, e, d = await ned_position(drone)
    yaw = await heading_deg(drone)
    ctx.log.info("take-off from (%.2f, %.2f, %.2f) m NED, heading %.1f deg", n, e, d, yaw)
    flight = OffboardFlight(drone, ctx, yaw)
    await flight.start((n, e, d))
    await arm_with_retries(drone, ctx)
    ph = ctx.begin("takeoff", altitude_m=altitude_m)
    await flight.line((n, e, -altitude_m), climb_m_s, ramp_s=1.0)
    await flight.hold(2.0)
    last = {"h": float("nan")}

    async def at_altitude() -> bool:
        flight._check()
        _, _, d_now = await ned_position(drone)
        last["h"] = -d_now
        return abs(-d_now - altitude_m) <= tolerance_m

    try:
        await wait_until(at_altitude, ctx, settle_s, f"the climb to {altitude_m:.2f} m", poll_s=0.05)
    except MissionError:
        await flight.stop()
        raise MissionError(f"take-off did not reach {altitude_m:.2f} m within {settle_s + 2.0:.0f} s of the climb "
                           f"setpoint: the vehicle reports {last['h']:.2f} m") from None
    await flight.hold(1.0)  # settle the vertical speed before the mission starts
    ctx.end(ph)
    ctx.log.info("take-off to %.2f m done at t=%.1f s", altitude_m, ctx.now())
    return flight


async def land_and_disarm(drone: Drone, ctx: MissionContext, flight: OffboardFlight | None) -> None:
    """Land with the autopilot's land mode, wait for touchdown and disarm."""
    ph = ctx.begin("land")
    await asyncio.wait_for(drone.action.land(), ctx.wall_timeout(5.0))
    if flight is not None:
        await flight.stop()

    async def landed() -> bool:
        return not await first(drone.telemetry.subscribe_armed(), 10.0, "armed")

    try:
        await wait_until(landed, ctx, 40.0, "touchdown and disarm")
    except MissionError:
        await asyncio.wait_for(drone.action.disarm(), ctx.wall_timeout(5.0))
    ctx.end(ph)


@contextlib.asynccontextmanager
async def offboard_flight(drone: Drone, ctx: MissionContext, altitude_m: float):
    """``async with offboard_flight(drone, ctx, h) as flight:`` — take off in OFFBOARD to ``h``, fly
    the body with ``flight``, and land and disarm on the way out, whatever happened inside."""
    flight = await takeoff_offboard(drone, ctx, altitude_m)
    try:
        yield flight
    finally:
        await land_and_disarm(drone, ctx, flight)


STANDALONE_CHECKS = ("max tilt", "horizontal tracking RMS", "vertical tracking RMS", "landed and disarmed")
"""The stability checks that need no truth: a vehicle the harness did not build is judged on its own
estimate (its attitude, its position against the mission's setpoints, its landed state)."""


class TelemetryLog:
    """A standalone flight's own telemetry (ODOMETRY: position, attitude; armed; landed state), for
    the checks of `STANDALONE_CHECKS` (`standalone_report`)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float, float, float]] = []  # (t, n, e, d, tilt_deg)
        self.armed: bool | None = None
        self.landed: str = ""

    async def follow(self, drone: Drone, ctx: MissionContext) -> None:
        async def odometry() -> None:
            async for od in drone.telemetry.subscribe_odometry():
                q = od.q
                # tilt: the angle between body z and NED down, cos = 1 - 2 (x^2 + y^2)
                c = min(max(1.0 - 2.0 * (q.x * q.x + q.y * q.y), -1.0), 1.0)
                p = od.position_body
                self.rows.append((ctx.now(), p.x_m, p.y_m, p.z_m, math.degrees(math.acos(c))))

        async def armed() -> None:
            async for a in drone.telemetry.subscribe_armed():
                self.armed = bool(a)

        async def landed() -> None:
            async for ls in drone.telemetry.subscribe_landed_state():
                self.landed = getattr(ls, "name", str(ls))  # the enum's name: str() gives its number

        await asyncio.gather(odometry(), armed(), landed())


def standalone_report(log_: TelemetryLog, ctx: MissionContext, checks, error: str = "") -> dict:
    """Figures and `STANDALONE_CHECKS` of a standalone flight from its own telemetry: max tilt while
    in the air, tracking RMS of the estimated position against the mission's setpoints (the
    setpoint in force at each sample, after take-off: the first phase's end), landed and disarmed."""
    import numpy as np

    a = np.array(log_.rows, float).reshape(-1, 5)
    sp = ctx.setpoints
    t_air = min((ph.t_end_s for ph in ctx.phases if ph.name == "takeoff" and math.isfinite(ph.t_end_s)), default=math.inf)
    t_land = min((ph.t_start_s for ph in ctx.phases if ph.name == "land"), default=math.inf)
    air = (a[:, 0] >= t_air) & (a[:, 0] <= t_land)
    h_rms = v_rms = float("nan")
    if sp and air.any():
        ts = np.array([s[0] for s in sp])
        ps = np.array([s[1] for s in sp], float)
        k = np.clip(np.searchsorted(ts, a[air, 0], side="right") - 1, 0, None)
        err = a[air, 1:4] - ps[k]
        h_rms = float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))))
        v_rms = float(np.sqrt(np.mean(err[:, 2] ** 2)))
    stability = {"max_tilt_deg": float(a[air, 4].max()) if air.any() else float("nan"),
                 "horizontal_rms_m": h_rms, "vertical_rms_m": v_rms,
                 "landed": int(log_.armed is False and "ON_GROUND" in log_.landed.upper()), "samples": int(a.shape[0]),
                 "last_armed": log_.armed, "last_landed_state": log_.landed}
    res = []
    for c in checks:
        if c.name not in STANDALONE_CHECKS:
            continue
        v = stability[c.figure.split(".")[-1]]
        ok = math.isfinite(v) and {"<=": v <= c.limit, "==": v == c.limit, ">=": v >= c.limit}[c.op]
        res.append({"name": c.name, "figure": c.figure, "value": v, "op": c.op, "limit": c.limit, "passed": bool(ok)})
    return {"stability": stability, "checks": res, "error": error,
            "passed": not error and bool(res) and all(c["passed"] for c in res),
            "phases": [[ph.name, ph.t_start_s, ph.t_end_s] for ph in ctx.phases]}


def standalone_main(run: Callable[[Drone, MissionContext], Awaitable[None]], defaults: dict, doc: str,
                    checks=STABILITY_CHECKS) -> None:
    """``main()`` of a mission: fly it alone against ``--url`` (wall-clock context). ``--report PATH``
    records the vehicle's own telemetry and writes the checks that need no truth (`standalone_report`);
    the exit status is then 1 when one fails."""
    import json
    import sys
    from pathlib import Path

    parser = argparse.ArgumentParser(description=doc)
    parser.add_argument("--url", default="udpin://0.0.0.0:14540", help="MAVLink connection URL")
    parser.add_argument("--report", default=None, help="write the checks that need no truth to this JSON file")
    for k, v in defaults.items():
        parser.add_argument(f"--{k.replace('_', '-')}", type=type(v), default=v)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    params = {k: getattr(args, k) for k in defaults}
    ctx = MissionContext(params=params)
    tlog = TelemetryLog()
    error = ""

    async def go() -> None:
        nonlocal error
        sdk, drone = await connect(args.url)
        await request_streams(drone)
        follower = asyncio.create_task(tlog.follow(drone, ctx)) if args.report else None
        try:
            await run(drone, ctx)
            if follower is not None:
                await asyncio.sleep(1.0)  # the landed state and the disarm after the mission's last wait
        except MissionError as exc:
            error = str(exc)
            if not args.report:
                raise
        finally:
            if follower is not None:
                follower.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await follower
            sdk.destroy()

    asyncio.run(go())
    if args.report:
        rep = standalone_report(tlog, ctx, checks, error)
        tmp = Path(args.report + ".tmp")
        tmp.write_text(json.dumps(rep, indent=1, default=float))
        tmp.replace(args.report)
        for c in rep["checks"]:
            print(f"[{'PASS' if c['passed'] else 'FAIL'}] {c['name']}: {c['value']} {c['op']} {c['limit']}")
        sys.exit(0 if rep["passed"] else 1)
