"""Fly a mission against a real PX4 SITL in lockstep with ``harness.world.sim.Simulation``.

Three parts run together:

* PX4 (``Px4Runner``), started in a fresh run directory with the version's GPS-denied
  parameter set; its console log and ULog stay there;
* the lockstep loop in a thread: ``Simulation.step(motors)`` -> ``HilBridge.send_step`` ->
  ``HilBridge.receive_actuators`` -> motors, once per physics step (250 Hz of vehicle time),
  as fast as PX4 answers; it records the truth;
* the mission on the asyncio loop: the real MAVSDK client on UDP 14540 + instance, the mission
  coroutine ``async def run(drone, ctx)`` (``missions.common.Drone``/``MissionContext``, clock =
  simulation time), and a telemetry task that records ekf2's ``ODOMETRY`` (``time_usec`` is
  ``vehicle_odometry.timestamp_sample``, PX4's lockstep clock, i.e. simulation time).

Only *our* PX4 is listened to: PX4 SITL's system id is ``1 + instance`` (rcS sets ``MAV_SYS_ID``),
and every other MAVLink system that shows up on the offboard port (an embedded-autopilot flight
or another PX4 sending to the same ``14540 + instance``, typically at the default instance 0) is
ignored with a warning. Its telemetry mixed into ours was what made ODOMETRY's time stamps run
backwards and ahead of the simulation clock and showed a height the vehicle never flew. The
instance's ports are checked free before PX4 starts (``PortInUseError``), and an ODOMETRY sample
whose stamp is not within a second of the simulation clock at reception, or goes backwards, is
dropped and counted.

PX4's hover thrust ``MPC_THR_HOVER`` is set to the simulated vehicle's hover throttle (0.59,
not the firmware's 0.5): with 0.5 the velocity loop's slow integrator (``MPC_Z_VEL_I_ACC``) has
to make up the difference and the last half metre of a climb takes seconds.

Errors stop everything cleanly with the logs kept: PX4 dying (``Px4RunnerError``), a lockstep
stall (``LockstepStallError``), the port taken (``PortInUseError``), a mission failure.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Awaitable, Callable

import numpy as np

from harness.autopilots.mavsdk_calls import install_call_executor
from harness.autopilots.px4.bridge import BridgeStats, FlowNoiseModel, HilBridge
from harness.autopilots.px4.discover import OFFBOARD_PORT_BASE, Px4Install, find_px4
from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner
from harness.autopilots.px4.session import (
    PX4_SYS_ID_BASE,
    FlightError,
    OdometryStats,
    check_instance_ports,
    default_run_dir,
    ev_velocity_params,
    hover_params,
    our_autopilot,
    raise_if_dead,
    record_odometry,
    set_rate,
    tear_down,
)
from harness.logs.schema import Topic
from harness.world.sim import AidingMode, SimConfig, Simulation
from uavsar.measurements import RadarAiding

log = logging.getLogger(__name__)


def px4_sim_config(aiding: AidingMode = AidingMode.TRUTH, **kw) -> SimConfig:
    """A ``SimConfig`` for PX4 flights: flow and range down to 0.03 m, so the landed vehicle
    (down radar ~0.058 m above the floor) gives ekf2 the flow it needs for a local position."""
    return SimConfig(aiding=aiding, **{"flow_min_distance_m": 0.03, "truth_range_min_m": 0.03, **kw})


@dataclass(frozen=True)
class Px4FlightConfig:
    """One PX4 flight.

    Attributes
    ----------
    sim : SimConfig
        The simulation (aiding TRUTH for the fast reference, EMULATED for the radar chain).
    instance : int
        PX4 instance (ports 4560 + i, 14540 + i, ...).
    speed_factor : float
        ``PX4_SIM_SPEED_FACTOR`` (scales PX4's link-loss timeouts; lockstep sets the pace).
    run_dir : Path | None
        Where PX4's log, ULog and the bridge's stats go; default ``runs/px4-<time>``.
    stall_timeout_s : float
        Wall seconds without an actuator message before a lockstep-stall error.
    max_sim_s : float
        Vehicle-time limit of the whole flight.
    wall_timeout_s : float
        Wall-time limit of the mission.
    truth_rate_hz : float
        Rate of the recorded truth series.
    odometry_rate_hz : float
        ODOMETRY rate asked of PX4.
    mission_params : dict
        Passed to the mission as ``ctx.params``.
    extra_params : tuple of (name, value)
        PX4 parameters set after the version's file.
    """

    sim: SimConfig = field(default_factory=lambda: px4_sim_config(AidingMode.TRUTH))
    instance: int = 0
    speed_factor: float = 1.0
    run_dir: Path | None = None
    stall_timeout_s: float = 10.0
    max_sim_s: float = 400.0
    wall_timeout_s: float = 1800.0
    truth_rate_hz: float = 50.0
    odometry_rate_hz: float = 50.0
    mission_params: dict = field(default_factory=dict)
    extra_params: tuple = ()
    external_px4: bool = False
    """PX4 runs elsewhere (e.g. the px4io/px4-sitl container): no runner, the bridge only listens.
    Its parameters are then that PX4's own; the GPS-denied set is not applied."""
    sim_host: str = "127.0.0.1"
    """Interface the bridge listens on (``0.0.0.0`` for PX4 in another container)."""
    radar_aiding: RadarAiding = RadarAiding.FLOW
    """``flow``: HIL_OPTICAL_FLOW as the paper; ``velocity``: the front radar's velocity as
    external-vision ODOMETRY (`harness.autopilots.px4.session.ev_velocity_params`)."""
    ekf_origin: bool = False
    """Set ekf2's global origin as a ground station does (`harness.autopilots.px4.session.OriginSender`,
    the scene's latitude and longitude at 0 m): what a plan's latitudes and longitudes need
    GPS-denied (AUTO.MISSION needs a global position). Offboard missions fly on local position alone."""

    def __post_init__(self) -> None:
        for name in ("speed_factor", "stall_timeout_s", "max_sim_s", "wall_timeout_s", "truth_rate_hz", "odometry_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Px4FlightConfig.{name} must be a finite number > 0, got {v!r}")


@dataclass
class FlightSeries:
    """Time series, ``t_s`` (T,) simulation time; arrays with trailing axis letters (``_T3``)."""

    t_s: np.ndarray
    p_N_T3: np.ndarray
    v_N_T3: np.ndarray
    extra: dict = field(default_factory=dict)


@dataclass
class FlightResult:
    """What a flight recorded: truth, ekf2's estimate, phases, bridge stats, timing and logs."""

    truth: FlightSeries
    estimate: FlightSeries
    phases: list
    bridge: BridgeStats
    run_dir: Path
    px4_version: str
    sim_s: float
    wall_s: float
    sim_compute_s: float
    error: str = ""
    frames: list = field(default_factory=list)
    px4_log: Path | None = None
    ulogs: list = field(default_factory=list)
    setpoints: list = field(default_factory=list)
    """The mission's commanded setpoints ``(t_s, p_N, v_N)`` (``MissionContext.setpoints``)."""
    sim: object = None
    """The ``harness.world.sim.Simulation`` that flew (scene, mounts, radar frames)."""
    odometry_stats: "OdometryStats | None" = None
    """ODOMETRY samples received, kept and dropped (``record_odometry``)."""

    @property
    def real_time_factor(self) -> float:
        """Vehicle seconds per wall second of the lockstep loop."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")

    def velocity_error_N_T3(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, v_est - v_true)`` at the estimate's times, truth linearly interpolated."""
        t = self.estimate.t_s
        if t.size == 0 or self.truth.t_s.size < 2:
            return t, np.zeros((0, 3))
        vt = np.stack([np.interp(t, self.truth.t_s, self.truth.v_N_T3[:, k]) for k in range(3)], axis=1)
        return t, self.estimate.v_N_T3 - vt

    def phase_windows(self, name: str) -> list[tuple[float, float]]:
        return [(p.t_start_s, p.t_end_s) for p in self.phases if p.name == name and math.isfinite(p.t_end_s)]

    def velocity_error_stats(self, windows: list[tuple[float, float]]) -> dict:
        """Mean and max |v_est - v_true| per NED axis over the union of ``windows`` [m/s]."""
        t, e = self.velocity_error_N_T3()
        m = np.zeros(t.shape, bool)
        for a, b in windows:
            m |= (t >= a) & (t <= b)
        if not m.any():
            return {"n": 0, "mean_abs_m_s": [float("nan")] * 3, "max_abs_m_s": [float("nan")] * 3}
        ae = np.abs(e[m])
        return {"n": int(m.sum()), "mean_abs_m_s": ae.mean(axis=0).tolist(), "max_abs_m_s": ae.max(axis=0).tolist()}

    def drift_m(self, window: tuple[float, float]) -> dict:
        """Over ``window``: true horizontal excursion (max distance from the start) and the change of
        ekf2's position error ``(p_est - p_true)`` between start and end, horizontal [m]."""
        a, b = window
        mt = (self.truth.t_s >= a) & (self.truth.t_s <= b)
        me = (self.estimate.t_s >= a) & (self.estimate.t_s <= b)
        if mt.sum() < 2 or me.sum() < 2:
            return {"true_excursion_m": float("nan"), "estimate_drift_m": float("nan")}
        p = self.truth.p_N_T3[mt, :2]
        exc = float(np.max(np.linalg.norm(p - p[0], axis=1)))
        te = self.estimate.t_s[me]
        pt = np.stack([np.interp(te, self.truth.t_s, self.truth.p_N_T3[:, k]) for k in range(2)], axis=1)
        err = self.estimate.p_N_T3[me, :2] - pt
        return {"true_excursion_m": exc, "estimate_drift_m": float(np.linalg.norm(err[-1] - err[0]))}

    def ground_contacts_in_flight(self, window: tuple[float, float]) -> int:
        """Number of separate ground contacts (on_ground rising edges) inside ``window``."""
        a, b = window
        m = (self.truth.t_s >= a) & (self.truth.t_s <= b)
        g = np.asarray(self.truth.extra.get("on_ground", np.zeros(self.truth.t_s.shape, bool)))[m].astype(int)
        return int(np.sum(np.diff(g) == 1) + (g[0] if g.size else 0))


class Px4Lockstep(threading.Thread):
    """The lockstep loop: simulation step, HIL_SENSOR out, HIL_ACTUATOR_CONTROLS in."""

    def __init__(self, sim: Simulation, bridge: HilBridge, max_sim_s: float, truth_every: int,
                 landed_range_m: float | None = None, recorder=None, odometry_rows: list | None = None,
                 pace_rtf: float | None = None) -> None:
        super().__init__(name="px4-lockstep", daemon=True)
        self.sim, self.bridge, self.max_sim_s, self.truth_every = sim, bridge, max_sim_s, truth_every
        self.landed_range_m = landed_range_m
        self.landed_flow_frames = 0
        self.landed_velocity_frames = 0
        self.recorder = recorder
        """`harness.flight.log_hook.FlightLogRecorder` or None: the flight log, written as it flies."""
        self.odometry_rows = odometry_rows if odometry_rows is not None else []
        self._odometry_logged = 0
        self.pace_rtf = pace_rtf
        """Free-running (``uavsar sim``): hold the vehicle clock to at most this many vehicle seconds
        per wall second, for clients that command in wall time; None: as fast as PX4 answers."""
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.t_s = 0.0
        self.wall_s = 0.0
        self.armed = False
        self.on_feet = True
        self._rows: list = []
        self.lock = threading.Lock()

    def run(self) -> None:
        motors = np.zeros(4)
        t0 = time.monotonic()
        k = 0
        try:
            while not self.stop_event.is_set():
                if self.pace_rtf is not None:  # the one wall-clock wait: pacing, never a decision
                    ahead = self.sim.t_s / self.pace_rtf - (time.monotonic() - t0)
                    if ahead > 0:
                        time.sleep(min(ahead, 0.05))
                        continue
                step = self.sim.step(motors)
                # on its feet: disarmed, or armed with motors that have not yet been able to lift
                # it (latched off at the first lift-off thrust, until the next disarm)
                self.on_feet = not self.armed or (self.on_feet and self._below_lift_off(motors))
                if step.radar is not None and self.on_feet:
                    if self.bridge.ev_R_BR is not None:
                        step = self._landed_velocity(step)
                    elif self.landed_range_m:
                        step = self._landed_flow(step)
                self.bridge.send_step(step)
                if self.recorder is not None:
                    self._log(step, k)
                cmd = self.bridge.receive_actuators()
                if cmd is not None:
                    self.armed = cmd.armed
                    motors = cmd.motors if cmd.armed else np.zeros(4)
                s = step.state
                self.t_s = float(s.t_s)
                if k % self.truth_every == 0:
                    with self.lock:
                        self._rows.append((s.t_s, *s.p_N, *s.v_N, *s.q_NB, float(s.on_ground), float(self.armed)))
                k += 1
                if s.t_s > self.max_sim_s:
                    raise FlightError(f"flight exceeded its vehicle-time limit of {self.max_sim_s:.0f} s")
        except BaseException as e:  # handed to the asyncio side
            self.error = e
        finally:
            self.wall_s = time.monotonic() - t0

    def _log(self, step, k: int) -> None:
        """The step into the flight log, and ekf2's ODOMETRY received since the last call at its own
        stamps (the MAVSDK task appends them; ``/autopilot/odometry`` is ekf2's, not resampled)."""
        self.recorder.on_step(step, None)
        if k % self.truth_every:
            return
        rows = self.odometry_rows
        n = len(rows)
        for r in rows[self._odometry_logged:n]:
            self.recorder.writer.write_odometry(Topic.AUTOPILOT_ODOMETRY, r[0], np.array(r[1:4]), np.array(r[4:7]),
                                                np.array(r[7:11]))
        self._odometry_logged = n

    def _below_lift_off(self, motors: np.ndarray) -> bool:
        """PX4's motor commands cannot lift the vehicle: their steady thrust, ``sum kT (u omega_max)^2``,
        is below 95 % of its weight, ``mean(u^2) < 0.95 u_hover^2`` (the airframe's hover throttle,
        what PX4's land detector compares against too). Armed but spooling up on the ground,
        the vehicle is still on its feet."""
        u_hover = float(self.sim.vehicle.params.hover_throttle)
        return bool(np.mean(np.square(motors)) < 0.95 * u_hover**2)

    def _landed_flow(self, step):
        """While PX4 reports disarmed, or armed with motor commands that have not yet been able to
        lift the vehicle (`_below_lift_off`), it stands on its feet and the down radar's floor
        echo is inside its minimum range: the range is invalid, so the flow conversion has no
        distance. Then use the landed sensor height ``landed_range_m`` (ekf2's own ground
        assumption, ``EKF2_MIN_RNG``); ekf2 needs that landed flow for the local position
        OFFBOARD arms on. Where the radar has no velocity either (the emulated front radar sees
        too few points from its landed height in the lab), a multicopter on its feet is
        at rest: the velocity is zero (a zero-velocity update) and the flow is the gyro's alone.
        Never used once the motors can lift it: without it, ekf2 dead-reckoned from arming to the
        first valid range in the climb (2.4 s in one PX4 lateral_pass), and the first flow after
        that gap pulled its yaw by 9 deg, which PX4 then flew as a 10-14 deg heading error."""
        from dataclasses import replace

        from uavsar.flow import flow_angles_rad, radar_to_body_velocity

        rad = step.radar
        vel = rad.velocity
        fl = rad.flow
        if fl.valid or not fl.integration_time_s > 0:
            return step
        gyro = np.array([fl.integrated_xgyro_rad, fl.integrated_ygyro_rad, fl.integrated_zgyro_rad])
        if not np.all(np.isfinite(gyro)):
            return step
        mount = self.sim.config.front_mount
        if vel is not None and getattr(vel, "valid", False) and np.all(np.isfinite(vel.v_R_m_s)):
            v_B, _ = radar_to_body_velocity(np.asarray(vel.v_R_m_s, float), R_BR=mount.R_BR,
                                            omega_B_rad_s=gyro / fl.integration_time_s, p_BR_B_m=mount.p_BR_B)
            how = "radar velocity"
        else:
            v_B, how = np.zeros(3), "zero velocity (on its feet, at rest)"
        d = float(self.landed_range_m)
        ix, iy = flow_angles_rad(v_B, d, gyro, fl.integration_time_s)
        self.landed_flow_frames += 1
        flow = replace(fl, integrated_x_rad=ix, integrated_y_rad=iy, distance_m=d, valid=True, quality=1,
                       reason=f"landed: distance = landed sensor height, {how}", v_B_m_s=tuple(float(x) for x in v_B))
        return replace(step, radar=replace(rad, flow=flow))

    def _landed_velocity(self, step):
        """The velocity-aiding twin of `_landed_flow`: on its feet a multicopter is at rest, so a scan
        with no velocity (too few points from its landed height) becomes the mount's velocity at rest,
        ``v_R = R_BR^T (omega_B x p_BR_B)`` (the body origin still), with a 0.05 m/s standard deviation
        per axis, what a radar gives on its feet: ekf2 needs EV samples to start before take-off."""
        from dataclasses import replace

        from uavsar.ego_velocity import VelocityEstimate

        rad = step.radar
        vel = rad.velocity
        if vel is not None and vel.valid:
            return step
        omega = np.asarray(step.imu.gyro_B_rad_s, float)
        if not np.all(np.isfinite(omega)):
            return step
        mount = self.sim.config.front_mount
        v_R = mount.R_BR.T @ np.cross(omega, mount.p_BR_B)
        self.landed_velocity_frames += 1
        landed = VelocityEstimate(v_R, np.eye(3) * 0.05**2, np.zeros(0, bool), 1.0, True, "landed: at rest on its feet",
                                  0, float("nan"), "landed", zero_velocity=True)
        return replace(step, radar=replace(rad, velocity=landed))

    def truth(self) -> FlightSeries:
        with self.lock:
            a = np.array(self._rows, float).reshape(-1, 13)
        return FlightSeries(a[:, 0], a[:, 1:4], a[:, 4:7], {"q_NB_T4": a[:, 7:11], "on_ground": a[:, 11] > 0.5,
                                                             "armed": a[:, 12] > 0.5})


def _elevation_var(sim: Simulation) -> float | None:
    """The front radar's radar-z velocity variance floor for ekf2 (`HilBridge`'s
    ``ev_elevation_var_m2_s2``): the solver's v_z prior where the solver has no elevation, else None."""
    from uavsar.ego_velocity import EgoSolver, EgoVelocityParams

    no_elevation = {EgoSolver.MLESAC_WLS_GROUND, EgoSolver.MLESAC_WLS_2D, EgoSolver.RANSAC_LSQ_2D}
    if EgoSolver(sim.config.ego_solver) in no_elevation:
        return float(EgoVelocityParams().planar_vz_var_m2_s2)
    return None


async def fly_px4(mission: Callable[..., Awaitable[None]], config: Px4FlightConfig = Px4FlightConfig(), *,
                  px4: Px4Install | str | None = None, recorder=None) -> FlightResult:
    """Fly ``mission`` (``async def run(drone, ctx)``) against PX4 SITL with the harness simulation.

    Parameters
    ----------
    mission : coroutine function
        Called as ``mission(drone, ctx)`` with a ``missions.common.Drone`` (a connected MAVSDK
        ``System`` and its plugins: ``drone.system``, ``.action``, ``.telemetry``, ``.offboard``,
        ``.param``) and a ``missions.common.MissionContext`` whose clock is simulation time.
    config : Px4FlightConfig
    px4 : Px4Install | str | None
        A found PX4, or a path for :func:`find_px4` (None: ``PX4_SITL``, then ``px4`` on PATH).
    recorder : harness.flight.log_hook.FlightLogRecorder, optional
        The flight log, written by the lockstep loop as it flies (the caller closes it).

    Returns
    -------
    FlightResult
        Truth and ekf2 series in simulation time, phases, bridge stats, real-time factor, logs.

    Raises
    ------
    FlightError
        With ``.result`` set to what was recorded; the cause is chained (``Px4RunnerError``,
        ``LockstepStallError``, ``PortInUseError``, ``MissionError``...).
    """
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    from missions.common import Drone, MissionContext

    install = None if config.external_px4 else (px4 if isinstance(px4, Px4Install) else find_px4(px4))
    run_dir = Path(config.run_dir) if config.run_dir else default_run_dir()
    run_dir.mkdir(parents=True, exist_ok=True)
    sim = Simulation(config.sim)
    if install is not None:
        check_instance_ports(config.instance)
    velocity = RadarAiding(config.radar_aiding) is RadarAiding.VELOCITY
    ev_params = ev_velocity_params(sim) if velocity else ()
    runner = None if install is None else Px4Runner(
        install, run_dir, Px4RunConfig(instance=config.instance, speed_factor=config.speed_factor,
                                       extra_params=(*hover_params(sim), *ev_params, *tuple(config.extra_params))))
    bridge = HilBridge(config.instance, host=config.sim_host, stall_timeout_s=config.stall_timeout_s,
                       speed_factor=config.speed_factor, physics_dt_s=sim.dt_s,
                       alive_check=runner.poll if runner else None, flow_noise=FlowNoiseModel(0.05, 0.5, 1),
                       ev_R_BR=sim.config.front_mount.R_BR if velocity else None,
                       ev_elevation_var_m2_s2=_elevation_var(sim) if velocity else None)
    landed = None
    if runner is not None:
        from harness.autopilots.px4.runner import read_params

        landed = float(read_params(runner.config.params_file or install.params_file()).get("EKF2_MIN_RNG", 0.0)) or None
    odo_rows: list = []
    loop_thread = Px4Lockstep(sim, bridge, config.max_sim_s, max(1, round(config.sim.physics_rate_hz / config.truth_rate_hz)),
                            landed_range_m=landed, recorder=recorder, odometry_rows=odo_rows)
    odo_stats = OdometryStats()
    # the lockstep loop's clock, watched by `_watch` and the bridge's stall timeout: waits in vehicle time alone
    ctx = MissionContext(params=dict(config.mission_params), clock=lambda: loop_thread.t_s, speed_factor=1.0,
                         watched_clock=not config.external_px4)
    error = ""
    cause: BaseException | None = None
    sdk = None
    tasks: list[asyncio.Task] = []
    t_wall0 = time.monotonic()
    executor = install_call_executor()
    try:
        bridge.listen()  # before PX4 starts, so a taken port fails first and PX4 connects at once
        if runner is not None:
            runner.start()
            bridge.flow_noise = FlowNoiseModel(float(runner.params.get("EKF2_OF_N_MIN", 0.15)),
                                               float(runner.params.get("EKF2_OF_N_MAX", 0.5)),
                                               int(runner.params.get("EKF2_OF_QMIN", 1)) or 1)
            runner.started_ok()
        await asyncio.get_running_loop().run_in_executor(None, bridge.accept, 60.0 if runner else 300.0)
        loop_thread.start()
        if config.ekf_origin and install is not None:
            tasks.append(asyncio.create_task(_set_origin(config.instance, sim, loop_thread)))
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        await sdk.add_any_connection(f"udpin://0.0.0.0:{OFFBOARD_PORT_BASE + config.instance}")
        system = await our_autopilot(sdk, PX4_SYS_ID_BASE + config.instance, loop_thread)
        drone = Drone(system)
        await set_rate(drone.telemetry.set_rate_odometry(config.odometry_rate_hz))
        tasks.append(asyncio.create_task(record_odometry(drone.telemetry, odo_rows, lambda: loop_thread.t_s,
                                                          odo_stats)))
        tasks.append(asyncio.create_task(_rtf_updater(ctx, loop_thread)))
        mission_task = asyncio.create_task(mission(drone, ctx))
        watch = asyncio.create_task(_watch(loop_thread))
        tasks += [mission_task, watch]  # awaited by tear_down, whatever ended the flight
        done, _ = await asyncio.wait({mission_task, watch}, timeout=config.wall_timeout_s,
                                     return_when=asyncio.FIRST_COMPLETED)
        for t in (mission_task, watch):
            if t not in done:
                t.cancel()
        if not done:
            raise FlightError(f"mission did not finish within {config.wall_timeout_s:.0f} s of wall time")
        for t in done:
            t.result()  # raises the mission's or the loop's error
        raise_if_dead(loop_thread)
        await _record_after_mission(loop_thread, AFTER_MISSION_S, config.stall_timeout_s)
    except BaseException as e:  # noqa: BLE001 - re-raised below with the recording
        cause = e
        error = f"{type(e).__name__}: {e}"
        log.error("PX4 flight failed: %s (logs in %s)", error, run_dir)
    finally:
        await tear_down(tasks, loop_thread, config.stall_timeout_s + 5.0, sdk, runner, bridge, executor=executor)
    a = np.array(odo_rows, float).reshape(-1, 11)
    est = FlightSeries(a[:, 0], a[:, 1:4], a[:, 4:7], {"q_NB_T4": a[:, 7:11]})
    result = FlightResult(
        truth=loop_thread.truth(), estimate=est, phases=list(ctx.phases), bridge=bridge.stats, run_dir=run_dir,
        px4_version=str(install.version) if install else "external", sim_s=loop_thread.t_s, wall_s=loop_thread.wall_s or (time.monotonic() - t_wall0),
        sim_compute_s=sim.wall_s, error=error, frames=sim.frames, setpoints=list(ctx.setpoints), sim=sim,
        px4_log=runner.log_path if runner else None, ulogs=runner.ulogs() if runner else [])
    result.odometry_stats = odo_stats
    log.info("flight: %.1f s of vehicle time in %.1f s (real-time factor %.2f; simulation %.1f s of it), %d odometry "
             "samples (%d dropped: %d outside the clock window, %d backwards), logs in %s", result.sim_s, result.wall_s,
             result.real_time_factor, result.sim_compute_s, est.t_s.size,
             odo_stats.received - odo_stats.kept, odo_stats.dropped_out_of_window, odo_stats.dropped_backwards, run_dir)
    if cause is not None:
        raise FlightError(f"PX4 flight failed: {error} (logs in {run_dir})", result) from cause
    return result


def run_px4_flight(mission: Callable[..., Awaitable[None]], config: Px4FlightConfig = Px4FlightConfig(), *,
                   px4: Px4Install | str | None = None, recorder=None) -> FlightResult:
    """Synchronous :func:`fly_px4` (runs its own event loop)."""
    return asyncio.run(fly_px4(mission, config, px4=px4, recorder=recorder))


async def _set_origin(instance: int, sim: Simulation, loop_thread: Px4Lockstep) -> None:
    """Send the EKF origin until PX4 confirms it (`OriginSender`; at 0 m: see `harness.flight.serve_px4`)."""
    from harness.autopilots.px4.session import OriginSender

    o = sim.vehicle.origin
    sender = OriginSender(instance, PX4_SYS_ID_BASE + instance, o.lat_deg, o.lon_deg, 0.0)
    try:
        while sender.confirmed_at_s is None:
            sender.poll(loop_thread.t_s)
            await asyncio.sleep(0.1)
    finally:
        sender.close()


async def _watch(loop_thread: Px4Lockstep) -> None:
    while True:
        raise_if_dead(loop_thread)
        await asyncio.sleep(0.1)


AFTER_MISSION_S = 0.5
"""Vehicle seconds the lockstep and the ODOMETRY recorder go on after the mission returns, so that
the record holds the state the mission left (its last wait saw PX4 disarm on the MAVLink link;
the HIL link's armed flag and ekf2's ODOMETRY after it come on their own)."""


async def _record_after_mission(loop_thread: Px4Lockstep, vehicle_s: float, stall_s: float) -> None:
    """Wait until the lockstep has run ``vehicle_s`` more of vehicle time; a loop that stands still
    for ``stall_s`` of wall time is an error."""
    t_end = loop_thread.t_s + vehicle_s
    last, stall_end = loop_thread.t_s, time.monotonic() + stall_s
    while loop_thread.t_s < t_end:
        raise_if_dead(loop_thread)
        if loop_thread.t_s != last:
            last, stall_end = loop_thread.t_s, time.monotonic() + stall_s
        elif time.monotonic() > stall_end:
            raise FlightError(f"lockstep stood still for {stall_s:.0f} s after the mission (t={loop_thread.t_s:.3f} s)")
        await asyncio.sleep(0.01)


async def _rtf_updater(ctx, loop_thread: Px4Lockstep) -> None:
    t_prev, w_prev = loop_thread.t_s, time.monotonic()
    while True:
        await asyncio.sleep(1.0)
        t, w = loop_thread.t_s, time.monotonic()
        if w > w_prev:
            ctx.speed_factor = max(0.05, (t - t_prev) / (w - w_prev))
        t_prev, w_prev = t, w


# ----------------------------------------------------------------------------- the proof flight
PROOF_DEFAULTS = {"altitude_m": 1.5, "hold_s": 20.0, "speed_m_s": 0.5, "leg_m": 2.0, "ramp_s": 1.0, "end_hold_s": 2.0}


async def arm_offboard(drone, ctx, *, vehicle_s: float = 120.0):
    """Wait for a local position, start OFFBOARD at the current position, and arm, retrying.

    MAVSDK's ``health.is_armable`` describes the *current* mode: before OFFBOARD is active a
    GPS-denied PX4 1.15 sits in a mode that cannot arm, so it stays False while PX4 itself
    says "Ready for takeoff". So: wait for a local position whose estimate has settled (at rest,
    steady height and heading: `missions.common.wait_healthy`), start OFFBOARD, then send
    ARM about every 2 s of vehicle time until accepted (PX4 refuses until ekf2's height and
    velocity checks pass, ~10-40 s after boot). Returns the ``OffboardFlight``.

    Not ``is_local_position_ok`` alone: it came before ekf2's heading was aligned to the
    magnetometer, which still read 0 deg for a vehicle facing 90 deg; the yaw setpoint taken then
    turned the vehicle 88 deg during the climb, and it flew its passes along the wrong axis into
    the lab's wall (a proof flight of 2026-12-12).
    """
    from missions.common import MissionError, OffboardFlight, heading_deg, ned_position, wait_healthy

    await wait_healthy(drone, ctx, vehicle_s)
    n, e, d = await ned_position(drone)
    flight = OffboardFlight(drone, ctx, await heading_deg(drone))
    await flight.start((n, e, d))
    t_end = ctx.now() + vehicle_s
    last = ""
    while True:
        try:
            await asyncio.wait_for(drone.action.arm(), ctx.wall_timeout(5.0))
            ctx.log.info("armed at t=%.1f s", ctx.now())
            return flight
        except asyncio.TimeoutError:
            last = "no answer"
        except Exception as exc:  # noqa: BLE001 - ActionError: PX4 denied; retry until the deadline
            last = str(exc)
        if ctx.now() > t_end:
            await flight.stop()
            raise MissionError(f"PX4 refused to arm for {vehicle_s:.0f} s of vehicle time (last: {last})")
        await ctx.sleep(2.0)


async def proof_mission(drone, ctx) -> None:
    """Take off to 1.5 m (OFFBOARD), hold 20 s, one lateral pass left and one right at 0.5 m/s
    over 2 m, land. Phases: ``takeoff``, ``hold``, ``pass`` (x2), ``land``; ``flight`` spans
    from the end of the take-off climb to the start of the landing."""
    from missions.common import land_and_disarm

    p = {**PROOF_DEFAULTS, **ctx.params}
    flight = await arm_offboard(drone, ctx)
    fl = None
    try:
        n0, e0, _ = flight.p
        ph = ctx.begin("takeoff", altitude_m=p["altitude_m"])
        await flight.line((n0, e0, -p["altitude_m"]), 0.5, ramp_s=1.0)
        await flight.hold(3.0)
        ctx.end(ph)
        fl = ctx.begin("flight")
        ph = ctx.begin("hold")
        await flight.hold(p["hold_s"])
        ctx.end(ph)
        yaw = math.radians(flight.yaw_deg)
        left_N = (math.sin(yaw), -math.cos(yaw), 0.0)
        n0, e0, d0 = flight.p
        half = p["leg_m"] / 2
        for sign, name in ((1.0, "left"), (-1.0, "right")):
            target = (n0 + sign * left_N[0] * half, e0 + sign * left_N[1] * half, d0)
            start = (n0 - sign * left_N[0] * half, e0 - sign * left_N[1] * half, d0)
            if name == "left":
                await flight.line(start, p["speed_m_s"], ramp_s=p["ramp_s"])
                await flight.hold(p["end_hold_s"])
            ph = ctx.begin("pass", direction=name, speed_m_s=p["speed_m_s"])
            await flight.line(target, p["speed_m_s"], ramp_s=p["ramp_s"])
            ctx.end(ph)
            await flight.hold(p["end_hold_s"])
        await flight.line((n0, e0, d0), p["speed_m_s"], ramp_s=p["ramp_s"])
        await flight.hold(1.0)
    finally:
        if fl is not None:
            ctx.end(fl)
        await land_and_disarm(drone, ctx, flight)


def proof_metrics(result: FlightResult) -> dict:
    """The issue's figures: velocity error over the passes and the hold, hold drift, ground contacts."""
    passes = result.phase_windows("pass")
    holds = result.phase_windows("hold")
    flights = result.phase_windows("flight")
    return {
        "px4_version": result.px4_version,
        "passes": result.velocity_error_stats(passes),
        "hold": result.velocity_error_stats(holds),
        "hold_drift": result.drift_m(holds[0]) if holds else {},
        "ground_contacts_in_flight": result.ground_contacts_in_flight(flights[0]) if flights else None,
        "sim_s": result.sim_s,
        "wall_s": result.wall_s,
        "real_time_factor": result.real_time_factor,
        "sim_compute_s": result.sim_compute_s,
        "flow_sent": result.bridge.flow_sent,
        "flow_skipped": result.bridge.flow_skipped,
        "range_sent": result.bridge.range_sent,
        "range_skipped": result.bridge.range_skipped,
    }
