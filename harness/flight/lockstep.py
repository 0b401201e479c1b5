"""The embedded backend's physics thread and its lockstep with the MAVSDK mission.

:class:`PhysicsThread` steps the simulation and the embedded autopilot; :class:`Lockstep` lets it
move only while the mission waits (the telemetry marker protocol of the MAVLink face), so a seed
flies the same flight however loaded the machine is. See ``docs/embedded.md``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time

import numpy as np

from harness.flight.record import FlightRecord
from harness.world.sim import Simulation

log = logging.getLogger(__name__)


class PhysicsThread(threading.Thread):
    """Steps the simulation and the embedded autopilot; records truth and estimates at 50 Hz.

    Free-running (paced at ``max_rtf``), or in lockstep (``lockstep=True``): it steps only up to
    the physics step the mission granted (:meth:`grant`) and then stands still, so that what the
    mission sees and sends lands on the same physics steps in every run of a seed.
    """

    def __init__(self, sim: Simulation, ap, rec: FlightRecord, max_rtf: float, log_writer=None,
                 lockstep: bool = False) -> None:
        super().__init__(name="uavsar-physics", daemon=True)
        self.sim, self.ap, self.rec, self.max_rtf = sim, ap, rec, max_rtf
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.log_writer = log_writer
        self._t_wall0 = time.monotonic()
        self._cond = threading.Condition()
        self._granted: int | None = 0 if lockstep else None  # physics steps; None: free-running
        self.steps = 0

    def grant(self, steps: int) -> None:
        """Lockstep: run until ``steps`` physics steps in all."""
        with self._cond:
            self._granted = int(steps)
            self._cond.notify_all()

    def release(self) -> None:
        """Leave lockstep: run free (paced) from now on."""
        with self._cond:
            self._granted = None
            self._cond.notify_all()

    def stop(self) -> None:
        self.stop_event.set()
        with self._cond:
            self._cond.notify_all()

    def run(self) -> None:
        try:
            sim, ap = self.sim, self.ap
            u = np.zeros(4)
            k = 0
            decim = max(1, int(round(sim.config.physics_rate_hz / 50.0)))
            t_wall0 = time.monotonic()
            t_sim0 = sim.t_s
            while not self.stop_event.is_set():
                with self._cond:
                    paced_before = self._granted is None
                    while self._granted is not None and k >= self._granted and not self.stop_event.is_set():
                        self._cond.wait(0.05)
                    locked = self._granted is not None
                if self.stop_event.is_set():
                    break
                if not locked and not paced_before:  # just released: pace from here
                    t_wall0, t_sim0 = time.monotonic(), sim.t_s
                out = sim.step(u)
                u = ap.step(out)
                k += 1
                self.steps = k
                if k % decim == 0:
                    s = out.state
                    od = ap.odometry()
                    self.rec.add_truth(s.t_s, s.p_N, s.v_N, s.q_NB, s.on_ground)
                    self.rec.add_estimate(s.t_s, od.p_N, od.v_N, od.q_NB, od.armed)
                if self.log_writer is not None:
                    self.log_writer.on_step(out, ap)
                if locked:
                    continue
                # pace: never more than max_rtf x real time
                ahead = (sim.t_s - t_sim0) / self.max_rtf - (time.monotonic() - t_wall0)
                if ahead > 0.002:
                    time.sleep(ahead)
        except BaseException as exc:  # surfaced by the runner
            self.error = exc
            log.exception("physics thread failed")


class StepHooks:
    """Several physics-step hooks as one (``PhysicsThread(log_writer=...)``): each hook's
    ``on_step(out, ap)`` in order."""

    def __init__(self, hooks) -> None:
        self.hooks = list(hooks)

    def on_step(self, out, ap) -> None:
        for h in self.hooks:
            h.on_step(out, ap)


LOCKSTEP_STALL_S = 120.0
"""Wall seconds without progress after which the lockstep ends a run as an error naming what stalled.

Progress is the physics stepping, a setpoint arriving, a telemetry marker coming back: a long
grant on a slow host is not a stall, only standing still is. A 4 ms physics step with both radars
takes about 60 ms of wall time on one core, so 120 s is over 1000 times the slowest step seen, and
holds at 4x oversubscription of the cores (docs/reliability.md)."""

MARKER_RETRY_S = 1.0
"""Wall seconds after which a telemetry burst whose marker MAVSDK has not delivered is asked for
again. On a loaded host the kernel may drop UDP datagrams between the MAVLink face and MAVSDK; a
repeat describes the same state (the physics stands still), so it changes nothing but the wait."""


class Lockstep:
    """The mission's side of lockstep: ``MissionContext.advance``.

    ``advance(s)``: (1) wait until the autopilot holds the setpoint the mission last sent
    (``ctx.expected_setpoint``; the physics must not move on before a command has landed), (2)
    grant the physics thread the steps of ``s`` (rounded up to whole 4 ms steps, at least one)
    and wait for it to stand still there, (3) ask the MAVLink face for a burst of every stream
    from that state followed by a numbered marker, and wait until MAVSDK delivers the marker
    (asking again every ``MARKER_RETRY_S`` of wall time: a datagram may be lost): MAVSDK hands
    on messages in the order they came, so whatever telemetry the mission reads next describes
    the state it stopped at, however slow the machine. No wall-clock time decides anything here:
    a wait ends as an error only when nothing has moved for ``stall_s`` of wall time.
    """

    def __init__(self, sim: Simulation, physics: PhysicsThread, ap, stall_s: float = LOCKSTEP_STALL_S) -> None:
        if not (math.isfinite(stall_s) and stall_s > 0):
            raise ValueError(f"stall_s must be a finite number > 0, got {stall_s!r}")
        self.sim, self.physics, self.ap, self.stall_s = sim, physics, ap, float(stall_s)
        self.ctx = None
        self.marker_seen = 0
        self.marker_retries = 0
        self._matched = None
        self._dt = 1.0 / sim.config.physics_rate_hz

    async def watch_markers(self, drone) -> None:
        """Background task: the newest lockstep marker MAVSDK delivered."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        from harness.autopilots.embedded.mavlink_face import LOCKSTEP_MARKER

        name = LOCKSTEP_MARKER.decode()
        async for msg in MavlinkDirectAsync(drone.system).subscribe_message("NAMED_VALUE_INT"):
            try:
                fields = json.loads(msg.fields_json)
            except ValueError:
                continue
            if str(fields.get("name", "")).rstrip("\x00") == name:
                self.marker_seen = max(self.marker_seen, int(fields.get("value", 0)))

    async def _until(self, done, what: str, progress=None, every=None) -> None:
        """Wait until ``done()``; error when neither ``done`` nor ``progress()`` changed for ``stall_s``
        of wall time. ``every``: ``(seconds, action)`` run each time that much wall time passed."""
        now = time.monotonic()
        stall_end = now + self.stall_s
        last = progress() if progress is not None else None
        next_action = now + every[0] if every is not None else math.inf
        while not done():
            if self.physics.error is not None:
                raise RuntimeError(f"simulation failed: {self.physics.error!r}")
            now = time.monotonic()
            if progress is not None:
                p = progress()
                if p != last:
                    last, stall_end = p, now + self.stall_s
            if now > stall_end:
                from missions.common import MissionError

                raise MissionError(f"lockstep: {what}: nothing moved for {self.stall_s:.0f} s of wall time "
                                   f"(t={self.sim.t_s:.3f} s)")
            if now >= next_action:
                every[1]()
                next_action = now + every[0]
            await asyncio.sleep(0.0005)

    def _holds_expected(self) -> bool:
        exp = self.ctx.expected_setpoint if self.ctx is not None else None
        if exp is None:
            return True
        sp = self.ap.offboard_setpoint()
        if sp is None:
            return False
        p, v, yaw_deg = exp
        # MAVLink carries float32: the setpoint sent is the float32 of the mission's, to its last
        # bit. A looser match (it was 1 mm) also takes the previous setpoint where a ramp moves
        # less than that in a tick, and which of the two is flown then depends on timing
        dyaw = (math.radians(yaw_deg) - sp.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        if (np.allclose(sp.p_N, p, rtol=1e-6, atol=1e-7) and np.allclose(sp.v_N, v, rtol=1e-6, atol=1e-7)
                and abs(dyaw) < 1e-6):
            self._matched = sp  # the very object checked: a later arrival cannot slip in between
            return True
        return False

    async def advance(self, vehicle_s: float) -> None:
        self._matched = None
        await self._until(self._holds_expected, "the autopilot did not receive the mission's setpoint")
        # fly exactly that setpoint until the next advance: a late repeat of the previous one from
        # MAVSDK's offboard thread must not overwrite it mid-step
        self.ap.latch_offboard_setpoint(self._matched)
        steps = self.physics.steps + max(1, math.ceil(vehicle_s / self._dt - 1e-6))
        self.physics.grant(steps)
        await self._until(lambda: self.physics.steps >= steps, "the simulation did not reach the granted time",
                          progress=lambda: self.physics.steps)
        face = self.ap.face
        if face is not None:
            first = face.request_burst()

            def again() -> None:
                self.marker_retries += 1
                face.request_burst()

            await self._until(lambda: self.marker_seen >= first, "MAVSDK did not deliver the telemetry marker",
                              every=(MARKER_RETRY_S, again))
        # the setpoint in force, sampled at every clock step (holds and polls send nothing new;
        # the tracking figures interpolate the record)
        exp = self.ctx.expected_setpoint if self.ctx is not None else None
        if exp is not None:
            self.ctx.record_setpoint(exp[0], exp[1])
