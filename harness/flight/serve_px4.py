"""``uavsar sim --backend px4``: a real PX4 SITL on the harness's vehicle, stood up for any client.

PX4 (the version's GPS-denied parameter set, `harness.autopilots.px4.runner.Px4Runner`) flies the
simulated vehicle through the HIL bridge in lockstep, exactly as ``uavsar fly --backend px4``
(`harness.flight.px4`), with two differences that come from having no mission of our own:

* **Free-running.** The lockstep loop is paced at ``speed_factor`` times real time at most
  (`harness.flight.px4.Px4Lockstep` ``pace_rtf``): clients command in wall time. Every decision still
  runs on the vehicle clock; only the pacing looks at the wall clock.
* **Clients connect to PX4 itself**, on PX4 SITL's own ports: the API link UDP 14540 + i (PX4's
  offboard link sends there: MAVSDK ``udpin://0.0.0.0:14540``) and the ground-station link UDP
  14550 (QGroundControl's default; PX4's GCS link). The harness keeps off both: it sends the
  EKF origin on PX4's onboard payload link (UDP 14280 + i) and reads ekf2's estimate afterwards
  from PX4's own ULog (`harness.logs.ulog`), so nothing the harness does takes a port a client
  expects.

**EKF origin.** GPS-denied, PX4 has only a local position; a plan is in latitude and longitude. As
a ground station does, the harness sends ``SET_GPS_GLOBAL_ORIGIN`` (the scene's latitude and
longitude, `harness.world.vehicle.GeoOrigin`) once ekf2 runs, and repeats it until PX4 reports that
origin in ``GPS_GLOBAL_ORIGIN`` (docs/px4.md, "GPS-denied missions"); the report says when
(``sim.origin``). Its altitude is sent as 0 m: ekf2 keeps the vehicle's altitude across the first
origin, counted from 0 m when it had none, so an origin at the scene's 488 m moved ekf2's local z
by +488 m; the take-off was planned from that height, and when the range finder reset it in the
climb the vehicle landed again. Plans in altitudes relative to home (QGroundControl's default)
are unaffected; AMSL altitudes read from 0 m.

**Stop.** SIGINT / SIGTERM at any time, or with ``until_landed`` the first disarm on the ground
after a take-off; then PX4 stops, and report.json, the PNGs, ``flight.mcap`` (ekf2's estimate
written into ``/autopilot/odometry`` from the ULog at its own stamps) and the ULog are left as
``uavsar fly --backend px4`` leaves them.
"""

from __future__ import annotations

import logging
import math
import time
import types
from collections.abc import Callable
from pathlib import Path

import numpy as np

from harness.flight.fly import Backend, FlightSetupError, FlyConfig, check_stack_setup, px4_report
from harness.flight.serve import (
    API_PORT_BASE,
    GCS_PORT_BASE,
    SPEED_FACTOR_MAX,
    Endpoints,
    ServeConfig,
    StopFlag,
    sim_checks,
)

log = logging.getLogger(__name__)

def serve_px4(cfg: ServeConfig, px4_path: str | None = None, echo: Callable[[str], None] = log.warning,
              on_ready: Callable[[Endpoints], None] | None = None) -> dict:
    """`harness.flight.serve.serve` on PX4 SITL (see the module docstring). Raises FlightSetupError for
    bad settings, no usable PX4 or a taken PX4 instance, before anything starts."""
    from harness.autopilots.px4.bridge import PortInUseError
    from harness.autopilots.px4.discover import Px4NotFound, Px4VersionError, find_px4
    from harness.autopilots.px4.session import check_instance_ports

    if not (math.isfinite(cfg.speed_factor) and 0 < cfg.speed_factor <= SPEED_FACTOR_MAX):
        raise FlightSetupError(f"speed factor must be in (0, {SPEED_FACTOR_MAX:g}], got {cfg.speed_factor}")
    if cfg.live:
        raise FlightSetupError("--live is served by the embedded backend only so far; use --no-live with --backend px4")
    fcfg = FlyConfig(mission="sim", backend=Backend.PX4, px4_path=px4_path, scene=cfg.scene, seed=cfg.seed,
                     out=Path(cfg.out), instance=cfg.instance, lockstep=False, live=False,
                     pointcloud_checkpoint=cfg.pointcloud_checkpoint, images=cfg.images, force=cfg.force, progress=False)
    check_stack_setup(fcfg)
    try:
        install = find_px4(px4_path)
        install.params_file()
        check_instance_ports(cfg.instance)
    except (Px4NotFound, Px4VersionError, PortInUseError) as exc:
        raise FlightSetupError(str(exc)) from None
    stop = StopFlag()
    stop.install()
    try:
        return _serve_px4(cfg, fcfg, install, stop, echo, on_ready)
    finally:
        stop.restore()


def _serve_px4(cfg: ServeConfig, fcfg: FlyConfig, install, stop: StopFlag, echo, on_ready) -> dict:
    from harness.autopilots.px4.bridge import FlowNoiseModel, HilBridge
    from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner, read_params
    from harness.autopilots.px4.session import PX4_SYS_ID_BASE, OriginSender, hover_params
    from harness.flight.log_hook import FlightLogRecorder
    from harness.flight.px4 import FlightResult, Px4Lockstep, px4_sim_config
    from harness.world.sim import AidingMode, Simulation

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.monotonic()
    sim = Simulation(px4_sim_config(AidingMode.EMULATED, scene=cfg.scene, seed=cfg.seed))
    runner = Px4Runner(install, out / "px4", Px4RunConfig(instance=cfg.instance, speed_factor=cfg.speed_factor,
                                                          extra_params=hover_params(sim)))
    bridge = HilBridge(cfg.instance, stall_timeout_s=10.0, speed_factor=cfg.speed_factor, physics_dt_s=sim.dt_s,
                       alive_check=runner.poll)
    recorder = FlightLogRecorder(out / "flight.mcap", sim.config.physics_rate_hz,
                                 metadata={"mission": "sim", "backend": "px4", "scene": cfg.scene, "seed": str(cfg.seed),
                                           "free_running": "true", "speed_factor": str(cfg.speed_factor)})
    landed = float(read_params(install.params_file()).get("EKF2_MIN_RNG", 0.0)) or None
    loop = Px4Lockstep(sim, bridge, math.inf, max(1, round(sim.config.physics_rate_hz / 50.0)), landed_range_m=landed,
                     recorder=recorder, pace_rtf=cfg.speed_factor)
    o = sim.vehicle.origin
    origin = OriginSender(cfg.instance, PX4_SYS_ID_BASE + cfg.instance, o.lat_deg, o.lon_deg, 0.0)  # see the module doc
    stopped_by, took_off, error = "signal", False, ""
    try:
        bridge.listen()
        runner.start()
        bridge.flow_noise = FlowNoiseModel(float(runner.params.get("EKF2_OF_N_MIN", 0.15)),
                                           float(runner.params.get("EKF2_OF_N_MAX", 0.5)),
                                           int(runner.params.get("EKF2_OF_QMIN", 1)) or 1)
        runner.started_ok()
        bridge.accept(60.0)
        loop.start()
        ends = Endpoints(API_PORT_BASE + cfg.instance, GCS_PORT_BASE, None)
        echo(f"uavsar sim: PX4 {install.version} on scene {cfg.scene}, seed {cfg.seed}, free-running at up to "
             f"{cfg.speed_factor:g} x real time; Ctrl-C stops it and writes {out / 'report.json'}")
        for line in ends.lines():
            echo(line)
        if on_ready is not None:
            on_ready(ends)
        next_status = time.monotonic() + 5.0
        while not stop.event.is_set():
            if loop.error is not None or not loop.is_alive():
                stopped_by, error = "simulation failed", repr(loop.error)
                break
            origin.poll(loop.t_s)
            took_off = took_off or (loop.armed and not sim.state.on_ground)
            if cfg.until_landed and took_off and not loop.armed and sim.state.on_ground:
                stopped_by = "landed"
                break
            now = time.monotonic()
            if now - t_wall > cfg.max_wall_s:
                stopped_by = "wall-time limit"
                break
            if now >= next_status:
                echo(f"t={loop.t_s:7.1f} s  rtf={loop.t_s / max(now - t_wall, 1e-3):4.2f}  "
                     f"{'armed' if loop.armed else 'disarmed'}{'' if sim.state.on_ground else ', in the air'}")
                next_status = now + 5.0
            stop.event.wait(0.1)
        if stop.signal is not None:
            stopped_by = stop.signal
        echo(f"stopping ({stopped_by}) at t={loop.t_s:.1f} s: writing the report")
    finally:  # in order, whatever failed: the loop (if it ran), then PX4, then the sockets
        stop.event.set()
        loop.stop_event.set()
        if loop.is_alive():
            loop.join(15.0)
        origin.close()
        runner.stop()
        bridge.close()
    truth = loop.truth()
    estimate = _ekf2_from_ulog(runner.ulogs(), recorder)
    phases = _airborne_phases(truth)
    result = FlightResult(truth=truth, estimate=estimate, phases=phases, bridge=bridge.stats, run_dir=out / "px4",
                          px4_version=str(install.version), sim_s=loop.t_s, wall_s=loop.wall_s, sim_compute_s=sim.wall_s,
                          error=error, frames=sim.frames, sim=sim, px4_log=runner.log_path, ulogs=runner.ulogs())
    status = "completed" if not error else f"simulation failed: {error}"
    mission_mod = types.SimpleNamespace(CHECKS=sim_checks(), DEFAULTS={})
    return px4_report(fcfg, mission_mod, result, status, time.monotonic() - t_wall, recorder,
                      extra={"sim": {"free_running": True, "speed_factor": cfg.speed_factor, "stopped_by": stopped_by,
                                     "took_off": took_off, "api_udp_port": API_PORT_BASE + cfg.instance,
                                     "gcs_udp_port": GCS_PORT_BASE,
                                     "origin": {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": 0.0,
                                                "sent": origin.sent, "confirmed_at_s": origin.confirmed_at_s}}})


def _ekf2_from_ulog(ulogs: list, recorder):
    """ekf2's estimate from PX4's own ULog (the last one written), also into the flight log's
    ``/autopilot/odometry`` at its own stamps; an empty series (and a warning) without one."""
    from harness.flight.px4 import FlightSeries
    from harness.logs.schema import Topic
    from harness.logs.ulog import UlogError, read_ulog

    empty = FlightSeries(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), {"q_NB_T4": np.zeros((0, 4))})
    if not ulogs:
        log.warning("PX4 wrote no ULog: the report has no ekf2 estimate")
        return empty
    try:
        u = read_ulog(ulogs[-1])
    except UlogError as exc:
        log.warning("ekf2's estimate unreadable (%s): the report has none", exc)
        return empty
    e = u.ekf2
    if e is None or e.t_s.size == 0:
        return empty
    t = e.t_s + u.t0_us * 1e-6  # PX4's clock is the lockstep's: vehicle time
    q = e.q_NB_xyzw if e.q_NB_xyzw is not None else np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    for k in range(t.size):
        recorder.writer.write_odometry(Topic.AUTOPILOT_ODOMETRY, float(t[k]), e.p_N[k], e.v_N[k], q[k])
    return FlightSeries(t, e.p_N, e.v_N, {"q_NB_T4": q})


def _airborne_phases(truth) -> list:
    """The report's phase ``pass`` (scope airborne): from the first lift-off while armed to the last
    touch-down (the synthetic-array acceptance is counted over the whole airborne time)."""
    from missions.common import Phase

    air = ~truth.extra["on_ground"] & truth.extra["armed"]
    if not air.any():
        return []
    k = np.flatnonzero(air)
    return [Phase("pass", float(truth.t_s[k[0]]), float(truth.t_s[k[-1]]), info={"scope": "airborne"})]

