"""``uavsar fly``: fly a MAVSDK mission against an autopilot backend and write the verdict.

The simulation (vehicle, sensors, emulated radars and estimators) runs in a thread; the mission
script runs in the asyncio loop and talks to the autopilot through the real MAVSDK client, exactly
as it would to PX4 or a real vehicle. Mission waits are in vehicle time (``ctx.clock`` is the
simulation clock). By default the two run in lockstep (:class:`Lockstep`): the simulation moves
only while the mission waits, so a seed flies the same flight however loaded the machine is.
With ``lockstep=False`` the simulation runs as fast as it can, capped at ``max_rtf`` times real
time so that the mission's setpoint stream stays dense in vehicle time.

Afterwards the flight's time series become ``report.json`` (stability, odometry, synthetic-array
acceptance, imaging, checks) and PNGs.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np

from harness.autopilots.px4.discover import MAX_INSTANCE, PX4_MAX_INSTANCE
from harness.flight.checks import evaluate_checks
from harness.flight.lockstep import LOCKSTEP_STALL_S, Lockstep, PhysicsThread, StepHooks
from harness.flight.record import FlightRecord
from harness.flight.report import odometry, sar_windows, stability
from harness.world.sim import AidingMode, Fault, SimConfig, Simulation
from radar_emulator.adc import Impairments
from uavsar.measurements import RadarAiding

log = logging.getLogger(__name__)


class Backend(str, Enum):
    EMBEDDED = "embedded"
    PX4 = "px4"


class FlightSetupError(RuntimeError):
    """A flight could not be set up (no PX4, port taken, unknown mission): exit status 2."""


@dataclass(frozen=True)
class FlyConfig:
    mission: str = "lateral_pass"
    backend: Backend = Backend.EMBEDDED
    px4_path: str | None = None
    scene: str = "lab"
    seed: int = 0
    mission_params: dict = field(default_factory=dict)
    out: Path = Path("runs/fly")
    aiding: AidingMode = AidingMode.EMULATED
    radar_aiding: RadarAiding = RadarAiding.FLOW
    """How the front radar's velocity reaches the embedded EKF: as flow with the down range (the
    paper's form, what PX4 is sent) or as its 3-D velocity in the radar frame (``docs/logs.md``).
    PX4: flow only so far (external-vision velocity is issue #19's PX4 half)."""
    max_rtf: float = 4.0
    instance: int = 0
    faults: tuple[Fault, ...] = ()
    deadline_s: float = 900.0
    """Wall-clock limit of the whole mission."""
    progress: bool = True
    log: bool = True
    """Record the flight to DIR/flight.mcap."""
    images: int = 8
    """How many accepted windows' range-angle images to draw one to a PNG (all of them are in
    ``sar_windows_all.png``; 0: none at all)."""
    pointcloud_checkpoint: str | None = None
    """U-Net checkpoint for the accepted windows' point clouds (None: the shipped default;
    ``"none"``: no point clouds). See `harness.flight.pointcloud`."""
    ekf_overrides: tuple[tuple[str, float], ...] = ()
    """``(EkfParams field, value)`` pairs set on the embedded autopilot's EKF (sweeps)."""
    front_impairments: "Impairments | None" = None
    """Emulator impairments of the front radar (None: the SimConfig default)."""
    down_impairments: "Impairments | None" = None
    """Emulator impairments of the down radar (None: the SimConfig default)."""
    px4_params: tuple[tuple[str, float], ...] = ()
    """PX4 parameters set after the version's file (PX4 backend only)."""
    lockstep: bool = True
    """Embedded backend: the vehicle clock moves only while the mission waits (``Lockstep``), so
    a seed flies the same flight every time; False: the simulation runs free, paced at
    ``max_rtf``, and the mission streams setpoints in wall time."""
    force: bool = False
    """Fly into an ``out`` that holds an earlier flight's results (else `FlightSetupError`)."""
    live: bool = False
    """Serve the flight live over the Foxglove WebSocket protocol on TCP 8765 + instance
    (`harness.logs.live`; the flight log's channels and schemas)."""


def _progress(cfg: FlyConfig):
    from rich.console import Console
    from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    return Progress(
        SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), disable=not cfg.progress, transient=False, console=Console(stderr=True),
    )


async def _fly_mission(cfg: FlyConfig, mission_mod, sim: Simulation, physics: PhysicsThread, url: str,
                       lockstep: Lockstep | None = None) -> tuple[list, list, str]:
    from harness.autopilots.mavsdk_calls import drain_call_executor, install_call_executor
    from missions.common import MissionContext, connect

    ctx = MissionContext(params=dict(cfg.mission_params), clock=lambda: sim.t_s, speed_factor=min(cfg.max_rtf, 1.0))
    executor = install_call_executor()
    sdk, drone = await connect(url, timeout_s=30.0)
    status = "completed"
    watch = None
    if lockstep is not None:
        lockstep.ctx = ctx
        ctx.advance = lockstep.advance
        watch = asyncio.create_task(lockstep.watch_markers(drone))
    try:
        with _progress(cfg) as prog:
            task = prog.add_task(f"{cfg.mission} ({cfg.backend.value})", total=None, info="")

            async def ticker():
                while True:
                    rtf = sim.t_s / max(time.monotonic() - physics._t_wall0, 1e-3)
                    phase = ctx.phases[-1].name if ctx.phases else "connecting"
                    prog.update(task, info=f"t={sim.t_s:6.1f} s  rtf={rtf:4.2f}  phase={phase}  frames={len(sim.frames)}")
                    ctx.speed_factor = max(rtf, 0.05)
                    if physics.error is not None:
                        raise RuntimeError(f"simulation failed: {physics.error!r}")
                    await asyncio.sleep(0.25)

            tick = asyncio.create_task(ticker())
            run = asyncio.create_task(mission_mod.run(drone, ctx))
            try:
                done, _ = await asyncio.wait({run, tick}, timeout=cfg.deadline_s, return_when=asyncio.FIRST_COMPLETED)
                if run in done:
                    run.result()
                elif tick in done:
                    tick.result()
                else:
                    status = f"timed out after {cfg.deadline_s:.0f} s wall"
            finally:
                for t in (run, tick):
                    t.cancel()
                await asyncio.gather(run, tick, return_exceptions=True)
    except Exception as exc:  # the mission failed: keep going to the report
        status = f"failed: {type(exc).__name__}: {exc}"
        log.error("mission %s: %s", cfg.mission, status)
    finally:
        if watch is not None:
            watch.cancel()
            await asyncio.gather(watch, return_exceptions=True)
        await drain_call_executor(executor)  # no MAVSDK call may be inside the library when it is destroyed
        sdk.destroy()
    return ctx.phases, ctx.setpoints, status


def default_backend(px4_path: str | None) -> str:
    """``px4`` when a PX4 SITL is found (from ``px4_path``, ``PX4_SITL`` or ``PATH``), else ``embedded``.

    Raises FlightSetupError when ``px4_path`` is given and holds no PX4 SITL.
    """
    from harness.autopilots.px4.discover import Px4NotFound, find_px4

    try:
        find_px4(px4_path)
        return Backend.PX4.value
    except (Px4NotFound, FileNotFoundError):
        if px4_path:
            raise FlightSetupError(f"--px4 {px4_path}: no PX4 SITL found there") from None
        return Backend.EMBEDDED.value


FLIGHT_RESULTS = ("report.json", "flight.mcap")
"""A flight's results: an ``out`` holding one of them needs ``FlyConfig.force``."""



def _udp_port_free(port: int) -> bool:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def check_setup(cfg: FlyConfig):
    """Everything a flight needs that can be checked before take-off; returns the mission module.

    Raises FlightSetupError for an unknown mission, a mission parameter the mission does not know
    (not in its ``DEFAULTS``), and whatever `check_stack_setup` refuses.
    """
    import missions

    try:
        mission_mod = missions.load(cfg.mission)
    except ValueError as exc:
        raise FlightSetupError(str(exc)) from None
    known = set(getattr(mission_mod, "DEFAULTS", {}))
    unknown = sorted(set(cfg.mission_params) - known)
    if unknown:
        raise FlightSetupError(f"mission parameter {unknown[0]!r} is not a parameter of {cfg.mission}; "
                               f"known: {', '.join(sorted(known)) or 'none'}")
    check_stack_setup(cfg)
    return mission_mod


def check_stack_setup(cfg: FlyConfig) -> None:
    """What the vehicle's side of a flight needs (``uavsar fly`` and ``uavsar sim``).

    Raises FlightSetupError for an unknown or malformed scene, an instance outside
    0..`MAX_INSTANCE`, a busy MAVLink port (embedded) or live-view port (``live``), a non-positive
    ``max_rtf`` or ``deadline_s``, a named point-cloud checkpoint that does not load (weights
    only), and an ``out`` that is a file or holds an earlier flight's results without ``force``.
    """
    from harness.outputs.files import OutputError, prepare_out_dir
    from radar_emulator.scene import SceneError, load_scene

    if not 0 <= cfg.instance <= MAX_INSTANCE:
        raise FlightSetupError(f"instance {cfg.instance} out of range 0..{MAX_INSTANCE} (MAVLink port 14540 + instance)")
    if cfg.backend is Backend.PX4 and cfg.instance > PX4_MAX_INSTANCE:
        raise FlightSetupError(f"instance {cfg.instance}: PX4 SITL instances are 0..{PX4_MAX_INSTANCE} (PX4 sends every "
                               "instance above 9 to the same API port, 14549)")
    for name in ("max_rtf", "deadline_s"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise FlightSetupError(f"{name} must be > 0, got {v}")
    try:
        load_scene(cfg.scene)
    except SceneError as exc:
        raise FlightSetupError(f"scene: {exc}") from None
    if cfg.pointcloud_checkpoint not in (None, "none"):  # one the user named must load (the default may be missing)
        from uavsar.pointcloud.grid import PointCloudError
        from uavsar.pointcloud.infer import load_checkpoint

        try:
            load_checkpoint(cfg.pointcloud_checkpoint, fuse=False)
        except PointCloudError as exc:
            raise FlightSetupError(f"--pointcloud: {exc}") from None
    try:
        prepare_out_dir(cfg.out, FLIGHT_RESULTS, cfg.force, what="flight results", create=False)
    except OutputError as exc:
        raise FlightSetupError(str(exc)) from None
    if cfg.backend is Backend.EMBEDDED and not _udp_port_free(14540 + cfg.instance):
        raise FlightSetupError(f"MAVLink port UDP {14540 + cfg.instance} (instance {cfg.instance}) is busy: another "
                               "flight or ground station holds it; pick another --instance")
    if cfg.live:
        from harness.logs.live import LIVE_PORT_BASE, tcp_port_free

        if not tcp_port_free(LIVE_PORT_BASE + cfg.instance):
            raise FlightSetupError(f"live view: TCP port {LIVE_PORT_BASE + cfg.instance} (instance {cfg.instance}) "
                                   "is busy: another flight's live view holds it; pick another --instance")


def fly(cfg: FlyConfig) -> dict:
    """Fly ``cfg.mission`` on ``cfg.backend``; write ``report.json`` and PNGs into ``cfg.out``.

    `check_setup` runs first: a bad mission, parameter, scene, instance or ``out`` is a
    FlightSetupError before anything starts.
    """
    mission_mod = check_setup(cfg)
    if cfg.backend is Backend.PX4:
        return _fly_px4(cfg, mission_mod)
    if not cfg.lockstep:
        return _fly_embedded(cfg, mission_mod)
    # one BLAS / torch thread: a matrix product split over another number of threads sums in
    # another order, and the last bits of a flight would depend on the machine's or the executor's
    # thread settings (Ray runs its tasks with OMP_NUM_THREADS=1: 2 of 15 runs of the example
    # sweep differed from the local pool's in the 8th digit)
    from harness.world.threads import one_core

    with one_core():
        return _fly_embedded(cfg, mission_mod)


@dataclass
class EmbeddedStack:
    """The embedded backend's side of one flight, before it flies: the simulation, the autopilot
    with its MAVLink face, the record, the flight log (``recorder``), the live view (``live`` and its
    step hook ``live_flight``) and the physics thread (not started)."""

    sim: Simulation
    ap: object
    rec: FlightRecord
    physics: PhysicsThread
    recorder: object | None = None
    live: object | None = None
    live_flight: object | None = None

    def close_io(self) -> None:
        """Stop the physics thread, the MAVLink face and the live imaging (the live server stays up)."""
        self.physics.stop()
        self.physics.join(timeout=10.0)
        self.ap.close()
        if self.live_flight is not None:
            self.live_flight.close()


def embedded_stack(cfg: FlyConfig, checks=(), wall_clock=None, metadata: dict | None = None) -> EmbeddedStack:
    """Build the embedded backend for ``cfg``: simulation, autopilot (MAVLink face on UDP
    14540 + instance), flight log, live view (``cfg.live``: Foxglove WebSocket on 8765 + instance,
    ``checks`` on its ``/checks``) and the physics thread, lockstep or free-running at ``cfg.max_rtf``.

    ``wall_clock``: the clock of the autopilot's dual-clock timeouts (default: the vehicle clock in
    lockstep, ``time.monotonic`` free-running)."""
    impairments = {k: v for k, v in (("front_impairments", cfg.front_impairments),
                                     ("down_impairments", cfg.down_impairments)) if v is not None}
    sim = Simulation(SimConfig(scene=cfg.scene, seed=cfg.seed, aiding=cfg.aiding, faults=cfg.faults, **impairments))
    from harness.autopilots.embedded.autopilot import AutopilotParams, EmbeddedAutopilot
    from harness.autopilots.embedded.ekf import EkfParams, radar_extrinsics
    from harness.autopilots.embedded.mavlink_face import attach_mavlink

    front = sim.config.front_mount
    ekf = EkfParams(**{"range_pos_B_m": tuple(float(x) for x in sim.config.down_mount.p_BR_B),
                       **radar_extrinsics(front.p_BR_B, front.R_BR),
                       "landed_height_m": sim.vehicle.params.rest_height_m, **dict(cfg.ekf_overrides)})
    # in lockstep the autopilot's dual-clock timeouts (offboard loss, auto-disarm) run on the vehicle
    # clock alone: a loaded host must not change what the vehicle does
    if wall_clock is None:
        wall_clock = (lambda: sim.t_s) if cfg.lockstep else time.monotonic
    ap = EmbeddedAutopilot(AutopilotParams(ekf=ekf, origin=sim.vehicle.origin, radar_aiding=cfg.radar_aiding),
                           vehicle_params=sim.vehicle.params,
                           wall_clock=wall_clock)
    out = Path(cfg.out)
    live = live_flight = None
    if cfg.live:
        from harness.logs.live import LIVE_PORT_BASE, LiveServer

        live = LiveServer(LIVE_PORT_BASE + cfg.instance)
    attach_mavlink(ap, f"udpout:127.0.0.1:{14540 + cfg.instance}")
    rec = FlightRecord()
    recorder = None
    hooks = []
    if cfg.log or live is not None:
        from harness.flight.log_hook import FlightLogRecorder

        recorder = FlightLogRecorder(out / "flight.mcap", sim.config.physics_rate_hz, mirror=live,
                                     metadata=metadata or _log_metadata(cfg))
        hooks.append(recorder)
    if live is not None:
        from harness.flight.live import LiveFlight

        clouds_fn, _ = _point_cloud_collector(cfg, None, model_only=True)
        live_flight = LiveFlight(recorder.writer, sim.config.front_mount, checks, clouds_fn,
                                 sim.config.physics_rate_hz)
        hooks.append(live_flight)
    physics = PhysicsThread(sim, ap, rec, cfg.max_rtf, log_writer=StepHooks(hooks) if hooks else None,
                            lockstep=cfg.lockstep)
    return EmbeddedStack(sim, ap, rec, physics, recorder, live, live_flight)


def embedded_report(cfg: FlyConfig, mission_mod, stack: EmbeddedStack, status: str, wall_s: float,
                    extra: dict | None = None) -> dict:
    """The report of a flight on the embedded backend (after `EmbeddedStack.close_io`); closes the
    flight log and the live view and writes the outputs. ``extra``: more top-level report keys."""
    sim, rec, recorder = stack.sim, stack.rec, stack.recorder
    report = build_report(cfg, mission_mod, sim, rec, status, wall_s, px4_version=None, events=stack.ap.events)
    report["fusion"] = stack.ap.fusion_summary()  # per aiding source: status counts, fused NIS against its dof
    report.update(extra or {})
    if stack.physics.error is not None:
        report["status"] = f"simulation failed: {stack.physics.error!r}"
    if recorder is not None:
        if stack.live_flight is not None:  # the live view wrote its windows as they flew
            report["live"] = {"url": stack.live.url, "messages": stack.live.n_published,
                              "dropped_windows": stack.live_flight.dropped_windows,
                              "figures": stack.live_flight.figures()}
        _close_flight_log(cfg, report, recorder, sar_windows_logged=stack.live_flight is not None)
    if stack.live is not None:
        stack.live.close()
    write_outputs(cfg, report, sim, rec)
    return report


def _log_metadata(cfg: FlyConfig) -> dict:
    return {"mission": cfg.mission, "backend": cfg.backend.value, "scene": cfg.scene, "seed": str(cfg.seed),
            "radar_aiding": RadarAiding(cfg.radar_aiding).value}


def _close_flight_log(cfg: FlyConfig, report: dict, recorder, sar_windows_logged: bool = False) -> None:
    """After the report: the gate's decision on every window and the pass's maps into the flight log,
    then close it (both backends)."""
    if not sar_windows_logged:
        recorder.write_sar_windows(report["sar"]["timeline"])
    if report.get("_maps") is not None:
        recorder.write_pass_maps(report["_maps"])
    recorder.close()
    if cfg.log:
        report["flight_log"] = str(recorder.path)


def _fly_embedded(cfg: FlyConfig, mission_mod) -> dict:
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.monotonic()
    stack = embedded_stack(cfg, checks=getattr(mission_mod, "CHECKS", ()))
    sim, ap, physics = stack.sim, stack.ap, stack.physics
    lockstep = Lockstep(sim, physics, ap) if cfg.lockstep else None
    physics.start()
    try:
        phases, setpoints, status = asyncio.run(_fly_mission(cfg, mission_mod, sim, physics,
                                                             f"udpin://0.0.0.0:{14540 + cfg.instance}", lockstep))
        # let the record see the state the mission left (touched down, disarmed): 0.5 s more of
        # vehicle time, however long the host takes for it (only a physics that stands still for
        # LOCKSTEP_STALL_S of wall time cuts it short, and says so)
        t_end = sim.t_s + 0.5
        if lockstep is not None:
            physics.grant(physics.steps + int(round(0.5 * sim.config.physics_rate_hz)))
        last, stall_end = physics.steps, time.monotonic() + LOCKSTEP_STALL_S
        while sim.t_s < t_end - 1e-9 and physics.is_alive() and physics.error is None:
            time.sleep(0.01)
            if physics.steps != last:
                last, stall_end = physics.steps, time.monotonic() + LOCKSTEP_STALL_S
            elif time.monotonic() > stall_end:
                status = f"{status}; the physics stood still for {LOCKSTEP_STALL_S:.0f} s after the mission"
                break
    finally:
        stack.close_io()
    stack.rec.phases, stack.rec.setpoints, stack.rec.frames = phases, setpoints, sim.frames
    return embedded_report(cfg, mission_mod, stack, status, time.monotonic() - t_wall)


def _fly_px4(cfg: FlyConfig, mission_mod) -> dict:
    """Fly on PX4 SITL through the lockstep HIL bridge; the same report as the embedded backend."""
    from harness.autopilots.px4.discover import Px4NotFound, Px4VersionError, find_px4
    from harness.autopilots.px4.session import FlightError
    from harness.flight.px4 import Px4FlightConfig, px4_sim_config, run_px4_flight

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        install = find_px4(cfg.px4_path)
        install.params_file()
    except (Px4NotFound, Px4VersionError) as exc:
        raise FlightSetupError(str(exc)) from None
    sim_cfg = px4_sim_config(cfg.aiding, scene=cfg.scene, seed=cfg.seed, faults=cfg.faults)
    pcfg = Px4FlightConfig(sim=sim_cfg, instance=cfg.instance, run_dir=out / "px4", mission_params=dict(cfg.mission_params),
                           wall_timeout_s=cfg.deadline_s, extra_params=tuple(cfg.px4_params),
                           radar_aiding=RadarAiding(cfg.radar_aiding),
                           ekf_origin=getattr(mission_mod, "PLAN_PATH", None) is not None)
    t_wall = time.monotonic()
    status = "completed"
    from harness.autopilots.px4.bridge import PortInUseError

    recorder = None
    if cfg.log:  # the same flight log as the embedded backend's (ekf2's ODOMETRY as /autopilot/odometry)
        from harness.flight.log_hook import FlightLogRecorder

        recorder = FlightLogRecorder(out / "flight.mcap", sim_cfg.physics_rate_hz, metadata=_log_metadata(cfg))
    def refused(msg: str) -> FlightSetupError:  # nothing flew: no log left behind
        if recorder is not None:
            recorder.close()
            recorder.path.unlink(missing_ok=True)
        return FlightSetupError(msg)

    try:
        result = run_px4_flight(mission_mod.run, pcfg, px4=install, recorder=recorder)
    except PortInUseError as exc:
        raise refused(str(exc)) from None
    except FlightError as exc:
        if isinstance(exc.__cause__, PortInUseError):
            raise refused(str(exc.__cause__)) from None
        if exc.result is None:
            raise refused(str(exc)) from None
        result, status = exc.result, f"failed: {exc}"
    return px4_report(cfg, mission_mod, result, status, time.monotonic() - t_wall, recorder)


def px4_report(cfg: FlyConfig, mission_mod, result, status: str, wall_s: float, recorder=None,
               extra: dict | None = None) -> dict:
    """The report of a flight on PX4 (``result``: `harness.flight.px4.FlightResult`), as
    `embedded_report` for the embedded backend: closes the flight log and writes the outputs.
    ``extra``: more top-level report keys."""
    rec = FlightRecord()
    tr, es = result.truth, result.estimate
    armed = tr.extra.get("armed", np.zeros(tr.t_s.shape, bool))
    for i in range(tr.t_s.size):
        rec.add_truth(tr.t_s[i], tr.p_N_T3[i], tr.v_N_T3[i], tr.extra["q_NB_T4"][i], bool(tr.extra["on_ground"][i]))
    q_est = es.extra.get("q_NB_T4", np.tile([0.0, 0.0, 0.0, 1.0], (es.t_s.size, 1)))
    idx = np.clip(np.searchsorted(tr.t_s, es.t_s), 0, max(tr.t_s.size - 1, 0))
    # ekf2's output before the mission saw it settle (its height still converging onto the range
    # finder, its heading not yet aligned) is no reference: score from the ``preflight`` window on
    t_ref = min((ph.t_start_s for ph in result.phases if ph.name == "preflight"), default=-math.inf)
    for i in np.flatnonzero(es.t_s >= t_ref):
        rec.add_estimate(es.t_s[i], es.p_N_T3[i], es.v_N_T3[i], q_est[i], bool(armed[idx[i]]) if armed.size else False)
    rec.phases, rec.setpoints, rec.frames = result.phases, result.setpoints, result.frames
    sim = result.sim
    report = build_report(cfg, mission_mod, sim, rec, status, wall_s, px4_version=result.px4_version)
    report["realtime_factor"] = result.real_time_factor
    b = result.bridge
    report["px4"] = {"run_dir": str(result.run_dir), "console_log": str(result.px4_log) if result.px4_log else None,
                     "ulogs": [str(u) for u in result.ulogs],
                     "sent": {"flow": b.flow_sent, "flow_invalid_not_sent": b.flow_skipped, "ev_velocity": b.ev_sent,
                              "ev_velocity_invalid_not_sent": b.ev_skipped, "range_valid": b.range_sent,
                              "range_invalid": b.range_skipped}}
    report["ekf2_fusion"] = _ekf2_fusion(result.ulogs)
    report.update(extra or {})
    if recorder is not None:
        _close_flight_log(cfg, report, recorder)
    write_outputs(cfg, report, sim, rec)
    return report


def _ekf2_fusion(ulogs: list) -> dict:
    """ekf2's aid-source consistency from the flight's ULog (`harness.autopilots.px4.consistency`),
    or why there is none."""
    from harness.autopilots.px4.consistency import ekf2_fusion_summary
    from harness.logs.ulog import UlogError

    if not ulogs:
        return {"skipped": "PX4 wrote no ULog"}
    try:
        return ekf2_fusion_summary(ulogs[-1])
    except UlogError as exc:
        return {"skipped": f"ULog unreadable: {exc}"}


def build_report(cfg: FlyConfig, mission_mod, sim: Simulation, rec: FlightRecord, status: str, wall_s: float,
                 px4_version: str | None, events=()) -> dict:
    from uavsar.radar_config import iwr1843

    radar = iwr1843()
    from uavsar.sar.beamformers import BeamformerKind, make_beamformer

    das = make_beamformer(BeamformerKind.DAS_FAR_FIELD)  # aperture -> range-angle PolarImage
    clouds_fn, pc_note = _point_cloud_collector(cfg, radar)
    sar = sar_windows(rec, sim.config.front_mount, radar, image_fn=das, on_accepted=clouds_fn)
    images = sar.pop("images")
    imaging = {"accepted_windows_imaged": len(images), "beamformer": "das"}
    clouds, maps = [], None
    if clouds_fn is None:
        imaging["pointcloud"] = {"skipped": pc_note}
        imaging["map"] = {"skipped": pc_note}
    else:
        from harness.flight.mapping import pass_maps

        imaging["pointcloud"], clouds = clouds_fn.evaluate(rec, sim.scene, sim.start_W, sim.config.front_mount, cfg.seed)
        imaging["pointcloud"]["checkpoint"] = pc_note
        imaging["map"], maps = pass_maps(rec, clouds_fn.taken, clouds_fn.cfar_points, sim.scene, sim.start_W,
                                         sim.config.front_mount, cfg.seed)
    report = {
        "mission": cfg.mission,
        "backend": cfg.backend.value,
        "px4_version": px4_version,
        "scene": cfg.scene,
        "seed": cfg.seed,
        "aiding": cfg.aiding.value,
        "radar_aiding": RadarAiding(cfg.radar_aiding).value,
        "mission_params": {**getattr(mission_mod, "DEFAULTS", {}), **cfg.mission_params},
        "status": status,
        "sim_time_s": sim.t_s,
        "wall_time_s": wall_s,
        "realtime_factor": sim.t_s / wall_s if wall_s > 0 else float("nan"),
        "stability": stability(rec),
        "odometry": odometry(rec),
        "sar": sar,
        "imaging": imaging,
        "events": [[float(t), str(e)] for t, e in events][:200],
        "faults": [asdict(f) for f in cfg.faults],
    }
    report["_images"] = images
    report["_clouds"] = clouds
    report["_maps"] = maps
    checks = evaluate_checks(report, getattr(mission_mod, "CHECKS", ()))
    if status != "completed":
        checks.insert(0, {"name": "mission completed", "figure": "status", "value": None, "op": "==", "limit": None, "passed": False})
    report["checks"] = checks
    report["passed"] = all(c["passed"] for c in checks)
    return report


def _point_cloud_collector(cfg: FlyConfig, radar, model_only: bool = False):
    """The U-Net's collector for the accepted windows and the checkpoint's name, or None and why not
    (``--pointcloud none``, or no usable checkpoint: the flight's report says so and goes on).
    ``model_only``: the `PointCloudModel` itself instead of a collector."""
    if cfg.pointcloud_checkpoint == "none":
        return None, "disabled"
    from harness.flight.pointcloud import FlightPointClouds
    from uavsar.pointcloud.grid import PointCloudError
    from uavsar.pointcloud.infer import DEFAULT_CHECKPOINT, PointCloudModel

    path = DEFAULT_CHECKPOINT if cfg.pointcloud_checkpoint is None else Path(cfg.pointcloud_checkpoint)
    try:
        model = PointCloudModel(path)
    except PointCloudError as exc:
        return None, str(exc)
    return (model if model_only else FlightPointClouds(radar, model)), str(path)


def write_outputs(cfg: FlyConfig, report: dict, sim: Simulation, rec: FlightRecord) -> None:
    from harness.flight import plots

    out = Path(cfg.out)
    images = report.pop("_images", [])
    clouds = report.pop("_clouds", [])
    maps = report.pop("_maps", None)
    pngs = plots.all_plots(out, report, sim, rec, images, clouds, n_single=cfg.images, maps=maps)
    report["pngs"] = [str(p.name) for p in pngs]
    from harness.outputs.files import atomic_write_text
    from harness.outputs.jsonio import jsonable

    atomic_write_text(out / "report.json", json.dumps(jsonable(report), indent=2))
