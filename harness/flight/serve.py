"""``uavsar sim``: the simulated vehicle stood up for any client, and the report when it stops.

The embedded backend's whole stack (JSBSim vehicle, both emulated radars and their estimators, the
embedded autopilot) comes up as for ``uavsar fly`` (`harness.flight.fly.embedded_stack`) and then
waits for clients the harness did not start: a MAVSDK or pymavlink script, QGroundControl, a plan.
It listens the way PX4 SITL does:

======================  =======================================================================
UDP 14540 + i           the API link (MAVSDK ``udpin://0.0.0.0:14540``, pymavlink
                        ``udpin:0.0.0.0:14540``): the autopilot sends there and answers its peer
UDP 14550 + i           the ground-station link (QGroundControl listens on 14550 by default): a
                        second MAVLink face on the same autopilot, with the same mission store
TCP 8765 + i            the live view (Foxglove WebSocket, `harness.logs.live`)
======================  =======================================================================

**Free-running.** There is no mission for a lockstep to wait on, so this is the one place where
wall time paces the vehicle: the physics runs at ``speed_factor`` times real time (at most: a host
that cannot keep up runs slower, and the report's ``realtime_factor`` says how fast it went). The
vehicle is still driven by vehicle time: every physics step, estimator and controller runs on the
simulation clock; only the pacing and the autopilot's link timeouts (offboard loss, auto-disarm:
the client's setpoints come in wall time) look at the wall clock. The report says so
(``sim.free_running``).

**Phases** come from the autopilot, not from a mission script (:class:`AutopilotPhases`):
``takeoff`` from leaving the ground until in the air, ``pass`` from then until the landing begins
(the synthetic-array acceptance is counted over the whole airborne time), ``land`` until the
disarm.

**Stop.** SIGINT (Ctrl-C) or SIGTERM at any time, or with ``until_landed`` the first disarm on the
ground after a take-off. Then the physics stops, and the report, PNGs and flight log are written as
``uavsar fly`` writes them (`harness.flight.fly.embedded_report`; every file through a temporary
name); a second signal while they are written is ignored, so nothing is left half-written.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from harness.autopilots.embedded.commander import FlightMode, LandedState
from harness.flight.fly import Backend, FlightSetupError, FlyConfig, check_stack_setup, embedded_report, embedded_stack
from harness.flight.lockstep import StepHooks

log = logging.getLogger(__name__)

API_PORT_BASE = 14540
"""UDP port of the API link of instance 0 (PX4 SITL's offboard link: MAVSDK's default)."""
GCS_PORT_BASE = 14550
"""UDP port of the ground-station link of instance 0 (where QGroundControl listens)."""
SPEED_FACTOR_MAX = 10.0  # = harness.cli.limits.SPEED_FACTOR_MAX
"""Fastest pacing asked of the free-running simulation: the embedded loop with both radars runs at
1.3-2.5 times real time on one core (``uavsar bench perf``); more only means "as fast as it can"."""


def sim_checks():
    """The checks of a ``uavsar sim`` flight: the autopilot's velocity against truth (0.05 m/s) and
    the stability checks but tracking (the client's commands are not known to the harness)."""
    from missions.common import DEFAULT_CHECKS

    return tuple(c for c in DEFAULT_CHECKS if "tracking" not in c.name)


@dataclass(frozen=True)
class ServeConfig:
    """Settings of ``uavsar sim`` (embedded backend)."""

    scene: str = "lab"
    seed: int = 0
    speed_factor: float = 1.0
    """Vehicle seconds per wall second the physics is paced at (an upper bound)."""
    out: Path = Path("runs/sim")
    until_landed: bool = False
    """Stop at the first disarm on the ground after a take-off (else only on a signal)."""
    instance: int = 0
    force: bool = False
    live: bool = True
    """Serve the live view on TCP 8765 + instance."""
    pointcloud_checkpoint: str | None = None
    images: int = 8
    max_wall_s: float = math.inf
    """Stop after this much wall time (tests; a signal or ``until_landed`` otherwise)."""

    def fly_config(self) -> FlyConfig:
        """The same flight as `FlyConfig` (what the report and the checks of the setup read)."""
        return FlyConfig(mission="sim", backend=Backend.EMBEDDED, scene=self.scene, seed=self.seed, out=Path(self.out),
                         max_rtf=self.speed_factor, instance=self.instance, lockstep=False, live=self.live,
                         pointcloud_checkpoint=self.pointcloud_checkpoint, images=self.images, force=self.force,
                         progress=False)


class AutopilotPhases:
    """The report's phases read off the autopilot at 50 Hz (a physics-step hook): see the module docstring.

    ``landed_after_takeoff`` is set at the first disarm on the ground after a take-off.
    """

    def __init__(self, physics_rate_hz: float) -> None:
        from missions.common import Phase

        self._Phase = Phase
        self.phases: list = []
        self._open: dict[str, object] = {}
        self._decim = max(1, round(physics_rate_hz / 50.0))
        self._k = 0
        self.took_off = False
        self.landed_after_takeoff = threading.Event()
        self.t_s = 0.0
        self.state = "disarmed"

    def _begin(self, name: str, t_s: float, **info) -> None:
        if name not in self._open:
            ph = self._Phase(name, t_s, info=info)
            self.phases.append(ph)
            self._open[name] = ph

    def _end(self, name: str, t_s: float) -> None:
        ph = self._open.pop(name, None)
        if ph is not None:
            ph.t_end_s = t_s

    def on_step(self, out, ap) -> None:
        self._k += 1
        if self._k % self._decim:
            return
        od = ap.odometry()
        t = out.state.t_s
        self.t_s = t
        ls = od.landed_state
        self.state = f"{'armed' if od.armed else 'disarmed'}, {od.mode.name}, {ls.name}"
        if od.armed:
            if "takeoff" not in self._open and "pass" not in self._open and "land" not in self._open \
                    and (ls in (LandedState.TAKEOFF, LandedState.IN_AIR) or od.mode is FlightMode.TAKEOFF):
                self._begin("takeoff", t)
            if "takeoff" in self._open and ls is LandedState.IN_AIR:
                self._end("takeoff", t)
                self.took_off = True
                self._begin("pass", t, scope="airborne")
            if (ls is LandedState.LANDING or od.mode is FlightMode.LAND) and "pass" in self._open:
                self._end("pass", t)
                self._begin("land", t)
        else:
            for name in list(self._open):
                self._end(name, t)
            if self.took_off and out.state.on_ground:
                self.landed_after_takeoff.set()

    def close(self, t_s: float) -> None:
        """End the phases still open at ``t_s`` (the end of the run)."""
        for name in list(self._open):
            self._end(name, t_s)


@dataclass(frozen=True)
class Endpoints:
    """Where clients connect."""

    api_udp_port: int
    gcs_udp_port: int
    live_url: str | None

    def lines(self) -> list[str]:
        out = [(f"MAVLink API link:  UDP {self.api_udp_port}  (MAVSDK: udpin://0.0.0.0:{self.api_udp_port}, "
                f"pymavlink: udpin:0.0.0.0:{self.api_udp_port})"),
               f"ground station:    UDP {self.gcs_udp_port}  (QGroundControl listens there by default)"]
        if self.live_url:
            out.append(f"live view:         {self.live_url}  (Foxglove: Open connection > Foxglove WebSocket)")
        return out


class StopFlag:
    """SIGINT / SIGTERM to a flag while the vehicle waits; ignored while the outputs are written."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: str | None = None
        self._saved: dict = {}

    def _on(self, signum, frame) -> None:
        if self.signal is None:
            self.signal = signal.Signals(signum).name
        self.event.set()

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for s in (signal.SIGINT, signal.SIGTERM):
            self._saved[s] = signal.signal(s, self._on)

    def restore(self) -> None:
        for s, h in self._saved.items():
            signal.signal(s, h)
        self._saved.clear()


def serve(cfg: ServeConfig, echo: Callable[[str], None] = log.warning,
          on_ready: Callable[[Endpoints], None] | None = None) -> dict:
    """Stand the vehicle up, wait for a stop, write the report; returns it (see the module docstring).

    ``echo`` gets the connection lines and a status line every few seconds; ``on_ready`` the
    endpoints once clients can connect. Raises FlightSetupError for bad settings or a busy port,
    before anything starts.
    """
    if not (math.isfinite(cfg.speed_factor) and 0 < cfg.speed_factor <= SPEED_FACTOR_MAX):
        raise FlightSetupError(f"speed factor must be in (0, {SPEED_FACTOR_MAX:g}], got {cfg.speed_factor}")
    fcfg = cfg.fly_config()
    check_stack_setup(fcfg)
    checks = sim_checks()
    mission_mod = types.SimpleNamespace(CHECKS=checks, DEFAULTS={})
    stop = StopFlag()
    stop.install()  # before anything starts: a Ctrl-C during the start-up is a stop like any other
    try:
        return _serve(cfg, fcfg, mission_mod, stop, echo, on_ready)
    finally:
        stop.restore()


def _serve(cfg: ServeConfig, fcfg: FlyConfig, mission_mod, stop: StopFlag, echo, on_ready) -> dict:
    from harness.autopilots.embedded.mavlink_face import MavlinkFace

    checks = mission_mod.CHECKS
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.monotonic()
    stack = embedded_stack(fcfg, checks=checks, wall_clock=time.monotonic,
                           metadata={"mission": "sim", "backend": "embedded", "scene": cfg.scene,
                                     "seed": str(cfg.seed), "free_running": "true",
                                     "speed_factor": str(cfg.speed_factor)})
    sim, ap, physics = stack.sim, stack.ap, stack.physics
    phases = AutopilotPhases(sim.config.physics_rate_hz)
    physics.log_writer = StepHooks([h for h in (physics.log_writer, phases) if h is not None])
    api = ap.face
    gcs = MavlinkFace(ap, url=f"udpout:127.0.0.1:{GCS_PORT_BASE + cfg.instance}", missions_of=api)
    stopped_by = "signal"
    try:
        gcs.start()
        physics.start()
        ends = Endpoints(API_PORT_BASE + cfg.instance, GCS_PORT_BASE + cfg.instance,
                         stack.live.url if stack.live is not None else None)
        echo(f"uavsar sim: scene {cfg.scene}, seed {cfg.seed}, free-running at up to {cfg.speed_factor:g} x real "
             f"time; Ctrl-C stops it and writes {out / 'report.json'}")
        for line in ends.lines():
            echo(line)
        if on_ready is not None:
            on_ready(ends)
        next_status = time.monotonic() + 5.0
        while not stop.event.is_set():
            if physics.error is not None or not physics.is_alive():
                stopped_by = "simulation failed"
                break
            if cfg.until_landed and phases.landed_after_takeoff.is_set():
                stopped_by = "landed"
                break
            now = time.monotonic()
            if now - t_wall > cfg.max_wall_s:
                stopped_by = "wall-time limit"
                break
            if now >= next_status:
                rtf = sim.t_s / max(now - t_wall, 1e-3)
                echo(f"t={sim.t_s:7.1f} s  rtf={rtf:4.2f}  {phases.state}")
                next_status = now + 5.0
            stop.event.wait(0.1)
        if stop.signal is not None:
            stopped_by = stop.signal
        echo(f"stopping ({stopped_by}) at t={sim.t_s:.1f} s: writing the report")
    finally:
        stop.event.set()
        stack.close_io()
        gcs.stop()
    phases.close(sim.t_s)
    stack.rec.phases, stack.rec.frames = phases.phases, sim.frames
    status = "completed" if physics.error is None else f"simulation failed: {physics.error!r}"
    report = embedded_report(fcfg, mission_mod, stack, status, time.monotonic() - t_wall,
                             extra={"sim": {"free_running": True, "speed_factor": cfg.speed_factor,
                                            "stopped_by": stopped_by, "took_off": phases.took_off,
                                            "api_udp_port": API_PORT_BASE + cfg.instance,
                                            "gcs_udp_port": GCS_PORT_BASE + cfg.instance,
                                            "mavlink_received": {"api": dict(sorted(api.received.items())),
                                                                 "gcs": dict(sorted(gcs.received.items()))}}})
    return report
