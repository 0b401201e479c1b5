"""A radar that the flight puts inside the floor or a solid (a hard landing compressing the gear, a
crash into a wall) renders no frame: the frame is flagged (invalid flow and range, reason
``radar_blocked``, the emulator's message in its note) and the simulation goes on. It once raised
the scene's SceneError out of the physics loop: `uavsar sim` stopped mid-landing and its client
waited ten minutes for a vehicle that no longer flew (CI, test_mavsdk_plan_import)."""

from __future__ import annotations

import numpy as np

from harness.world.sim import AidingMode, SimConfig, Simulation
from radar_emulator.scene import SceneError


def test_a_radar_inside_the_scene_gives_a_flagged_frame_not_a_crash():
    sim = Simulation(SimConfig(aiding=AidingMode.EMULATED, seed=3))
    real = sim._radar.emu_down.frame
    calls = {"n": 0}

    def fake_frame(pose, t0):  # FAKE emulator failure (unit test of the pipeline around it)
        calls["n"] += 1
        if calls["n"] == 2:
            raise SceneError("radar at (1.774, -0.259, -0.042) m is below or within 1 cm of the floor")
        return real(pose, t0)

    sim._radar.emu_down.frame = fake_frame
    frames = []
    for _ in range(int(0.35 / sim.dt_s)):  # three radar frames
        step = sim.step(np.zeros(4))
        if step.radar is not None:
            frames.append(step.radar)
    assert len(frames) == 3
    blocked = frames[1]
    assert blocked.note.startswith("radar_blocked") and "below" in blocked.note
    assert not blocked.flow.valid and not blocked.range.valid and blocked.flow.reason == "radar_blocked"
    assert blocked.velocity is None and np.isnan(blocked.range.distance_m)
    assert frames[2].note == "" and frames[2].range.t_s > blocked.range.t_s  # the next frame renders again
