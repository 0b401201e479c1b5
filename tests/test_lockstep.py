"""Lockstep between the physics thread and the mission (``harness.flight.fly``), with a fake simulation.

A fake simulation and autopilot (named as such) stand in for the real ones: what is tested is the
thread's stepping (it stands still until granted, stops exactly at the grant, runs free once
released) and the mission side's waits (``Lockstep.advance`` refuses to move the clock before
the autopilot holds the mission's setpoint, and fails with a clear error instead of hanging).
The real loop is flown end to end in tests/test_sweep.py and tests/test_flight_embedded.py.
"""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

import numpy as np
import pytest

from harness.flight.lockstep import Lockstep, PhysicsThread
from harness.flight.record import FlightRecord
from missions.common import MissionContext, MissionError

RATE_HZ = 250.0


class FakeSim:
    """Fake: a clock that advances 4 ms per step."""

    def __init__(self) -> None:
        self.t_s = 0.0
        self.config = SimpleNamespace(physics_rate_hz=RATE_HZ)

    def step(self, u):
        self.t_s += 1.0 / RATE_HZ
        return SimpleNamespace(state=SimpleNamespace(t_s=self.t_s, p_N=np.zeros(3), v_N=np.zeros(3),
                                                     q_NB=np.array([0, 0, 0, 1.0]), on_ground=True))


class FakeAutopilot:
    """Fake: holds whatever setpoint the test gives it; no MAVLink face."""

    def __init__(self) -> None:
        self.sp = None
        self.latched = None
        self.face = None

    def step(self, out):
        return np.zeros(4)

    def odometry(self):
        return SimpleNamespace(p_N=np.zeros(3), v_N=np.zeros(3), q_NB=np.array([0, 0, 0, 1.0]), armed=False)

    def offboard_setpoint(self):
        return self.sp

    def latch_offboard_setpoint(self, sp):
        self.latched = sp


def _wait_for(pred, timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def test_physics_stands_still_until_granted_and_stops_exactly_there():
    sim = FakeSim()
    th = PhysicsThread(sim, FakeAutopilot(), FlightRecord(), max_rtf=1000.0, lockstep=True)
    th.start()
    try:
        time.sleep(0.1)
        assert th.steps == 0 and sim.t_s == 0.0
        th.grant(25)
        assert _wait_for(lambda: th.steps == 25)
        time.sleep(0.1)
        assert th.steps == 25  # and no further
        th.release()
        assert _wait_for(lambda: th.steps > 100)  # free-running (paced at 1000 x)
    finally:
        th.stop()
        th.join(5.0)
    assert not th.is_alive() and th.error is None


def test_advance_waits_for_the_setpoint_then_runs_whole_steps():
    sim, ap = FakeSim(), FakeAutopilot()
    th = PhysicsThread(sim, ap, FlightRecord(), max_rtf=1000.0, lockstep=True)
    ls = Lockstep(sim, th, ap, stall_s=1.0)
    ctx = MissionContext(clock=lambda: sim.t_s, advance=ls.advance)
    ls.ctx = ctx
    th.start()
    try:
        # 0.05 s is 12.5 steps: rounded up to 13, deterministically
        asyncio.run(ctx.sleep(0.05))
        assert th.steps == 13
        # a setpoint the autopilot does not hold yet: the clock must not move; a bounded wait
        ctx.expected_setpoint = ((1.0, 2.0, -1.5), (0.5, 0.0, 0.0), 90.0)
        with pytest.raises(MissionError, match="did not receive the mission's setpoint"):
            asyncio.run(ctx.sleep(0.05))
        assert th.steps == 13
        # the previous tick's setpoint, half a millimetre away (a ramp's first ticks move less), is
        # not the one sent: which of the two is flown must not depend on timing
        ap.sp = SimpleNamespace(p_N=np.array([1.0, 2.0005, -1.5]), v_N=np.array([0.5, 0.0, 0.0]), yaw_rad=np.pi / 2)
        with pytest.raises(MissionError, match="did not receive the mission's setpoint"):
            asyncio.run(ctx.sleep(0.05))
        assert th.steps == 13
        # float32 on the wire: the float32 of the mission's setpoint matches
        ap.sp = SimpleNamespace(p_N=np.float32([1.0, 2.0, -1.5]).astype(float), v_N=np.array([0.5, 0.0, 0.0]),
                                yaw_rad=float(np.float32(np.pi / 2)))
        asyncio.run(ctx.sleep(0.02))
        assert th.steps == 18
        # the setpoint in force is recorded at the new time
        assert ctx.setpoints[-1] == (sim.t_s, (1.0, 2.0, -1.5), (0.5, 0.0, 0.0))
    finally:
        th.stop()
        th.join(5.0)
