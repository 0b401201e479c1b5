"""Every mission of ``missions/`` flown end to end on a real PX4 SITL through ``uavsar fly``'s path.

``harness.flight.fly.fly(FlyConfig(backend=Backend.PX4, ...))``: PX4 v1.15 in lockstep with the harness
simulation, the mission script on the real MAVSDK client, the same report and checks as the
embedded backend. Each flight must pass its own mission's ``CHECKS`` (velocity MAE <= 0.05 m/s,
altitude MAE <= 0.05 m, stability, synthetic-array acceptance for the passes...): the limits are
the missions', not this file's. With truth aiding ekf2 sees flow and range from the true motion,
so a failure there is the harness or the mission, not the radar chain; lateral_pass also flies
on the emulated radars (``slow``).

Instance 5 (ports 4565, 14545, 14585, 18575) keeps clear of hand-started PX4s and of embedded
flights at the default instance 0; a test skips, saying which port is taken, when another
flight holds it. Without PX4 the ``px4_path`` fixture skips with the advice to pass ``--px4``.

The unit tests at the end (no PX4) pin the pieces the missions rely on: the ODOMETRY recorder
drops samples stamped off the simulation clock or backwards (another vehicle on the port),
the instance's ports are checked before PX4 starts, and PX4's hover thrust is the vehicle's.
"""

from __future__ import annotations

import asyncio
import math
import socket
from types import SimpleNamespace

import pytest

from harness.autopilots.px4.bridge import PortInUseError
from harness.autopilots.px4.discover import check_ports
from harness.autopilots.px4.session import OdometryStats, check_instance_ports, hover_params, record_odometry
from harness.world.sim import AidingMode, SimConfig, Simulation

INSTANCE = 5


def _fly_px4(px4_path, tmp_path, mission: str, aiding: AidingMode, radar_aiding: str = "flow") -> dict:
    from harness.flight.fly import Backend, FlyConfig, fly
    from uavsar.measurements import RadarAiding

    taken = [f"{n} {p['port']}" for n, p in check_ports(INSTANCE).items() if not p["free"]]
    if taken:
        pytest.skip(f"PX4 instance {INSTANCE} ports taken ({', '.join(taken)}): another flight is running there")
    report = fly(FlyConfig(mission=mission, backend=Backend.PX4, px4_path=str(px4_path.binary), aiding=aiding,
                           instance=INSTANCE, out=tmp_path / mission, progress=False, images=0,
                           radar_aiding=RadarAiding(radar_aiding)))
    failed = [f"{c['name']}: {c['value']} {c['op']} {c['limit']}" for c in report["checks"] if not c["passed"]]
    assert report["passed"], (f"{mission} on PX4 ({aiding.value}) failed, status {report['status']!r}: "
                              f"{'; '.join(failed)} (run in {tmp_path / mission})")
    return report


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.parametrize("mission", ["lateral_pass", "hover", "altitude_steps", "yaw_rotation", "box"])
def test_mission_flies_on_px4_truth_aiding(px4_path, tmp_path, mission):
    _fly_px4(px4_path, tmp_path, mission, AidingMode.TRUTH)


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.slow
def test_lateral_pass_flies_on_px4_emulated_radar(px4_path, tmp_path):
    _fly_px4(px4_path, tmp_path, "lateral_pass", AidingMode.EMULATED)


@pytest.mark.px4
@pytest.mark.flight
@pytest.mark.slow
def test_lateral_pass_on_px4_with_radar_velocity_as_external_vision(px4_path, tmp_path):
    """``--radar-aiding velocity`` on PX4: ekf2 is sent the front radar's velocity as EV ODOMETRY (no
    flow). The mission's own checks (velocity MAE <= 0.05 m/s against truth, altitude, tracking)
    must pass, and the flight leaves the same flight log as the embedded backend's, with ekf2's
    odometry in it."""
    from harness.logs.reader import FlightLogReader
    from harness.logs.schema import Topic

    report = _fly_px4(px4_path, tmp_path, "lateral_pass", AidingMode.EMULATED, radar_aiding="velocity")
    sent = report["px4"]["sent"]
    assert sent["flow"] == 0 and sent["ev_velocity"] > 0.9 * report["odometry"]["radar_frames"]
    log = FlightLogReader(report["flight_log"]).read([Topic.IMU, Topic.AUTOPILOT_ODOMETRY, Topic.RADAR_FRONT_POINTS])
    assert len(log[Topic.RADAR_FRONT_POINTS]) == report["odometry"]["radar_frames"]
    assert len(log[Topic.AUTOPILOT_ODOMETRY]) > 40 * report["sim_time_s"]  # ekf2's, asked at 50 Hz


# ----------------------------------------------------------------------------- unit tests, no PX4
def _odometry_sample(t_s: float, z_m: float = -1.0):
    """One ODOMETRY as MAVSDK hands it over (fields the recorder reads; NED velocity frame)."""
    v3 = SimpleNamespace
    return SimpleNamespace(time_usec=int(round(t_s * 1e6)), position_body=v3(x_m=0.0, y_m=0.0, z_m=z_m),
                           velocity_body=v3(x_m_s=0.5, y_m_s=0.0, z_m_s=0.0), q=v3(w=1.0, x=0.0, y=0.0, z=0.0),
                           child_frame_id=1)


class _FakeTelemetry:
    """Fake of MAVSDK's telemetry plugin (unit test only): replays ODOMETRY samples, each received
    at a given simulation time."""

    def __init__(self, items, clock_box):
        self.items, self.clock_box = items, clock_box

    async def subscribe_odometry(self):
        for t_rx, od in self.items:
            self.clock_box[0] = t_rx
            yield od


def test_odometry_recorder_keeps_our_clock_and_drops_strangers():
    # ours: stamped 4 ms before reception (ekf2's output predictor sample); a stranger: an embedded
    # autopilot on the same port whose clock is 20 s ahead; one sample out of order
    clock = [0.0]
    items = [(1.004, _odometry_sample(1.000)), (1.024, _odometry_sample(21.3, z_m=-1.5)),
             (1.044, _odometry_sample(1.040)), (1.064, _odometry_sample(1.020)), (1.084, _odometry_sample(1.080))]
    rows: list = []
    stats = OdometryStats()
    asyncio.run(record_odometry(_FakeTelemetry(items, clock), rows, lambda: clock[0], stats))
    assert [round(r[0], 3) for r in rows] == [1.0, 1.04, 1.08]
    assert all(r[3] == -1.0 for r in rows), "the stranger's height leaked into the estimate"
    assert (stats.received, stats.kept, stats.dropped_out_of_window, stats.dropped_backwards) == (5, 3, 1, 1)


def test_instance_ports_taken_is_a_clear_error():
    port = check_ports(INSTANCE + 3)["offboard_api"]["port"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            pytest.skip(f"UDP {port} already taken by someone else")
        with pytest.raises(PortInUseError, match=f"instance {INSTANCE + 3}.*{port}"):
            check_instance_ports(INSTANCE + 3)


def test_px4_hover_thrust_is_the_vehicles():
    sim = Simulation(SimConfig())
    params = dict(hover_params(sim))
    # VehicleParams: hover throttle sqrt(m g0 / T_max) = 0.59 for the x500-like airframe (not PX4's 0.5)
    assert math.isclose(params["MPC_THR_HOVER"], sim.vehicle.params.hover_throttle, abs_tol=1e-3)
    assert 0.5 < params["MPC_THR_HOVER"] < 0.7
    # landed height of the body origin (~0.12 m: sensor 0.058 m + lever arm 0.06 m), not the sensor's
    assert math.isclose(params["EKF2_MIN_RNG"], sim.vehicle.params.rest_height_m, abs_tol=1e-3)
    assert 0.08 < params["EKF2_MIN_RNG"] < 0.2


def test_a_watched_vehicle_clock_bounds_waits_by_vehicle_time_alone(monkeypatch):
    """A PX4 flight's clock is the lockstep loop's, which the harness watches: a slow host (here the
    wall clock jumping 10^6 s between polls) must not end a wait that vehicle time has not ended.
    Without ``watched_clock`` (a real vehicle, a free-running sim) the wall bound still holds."""
    import missions.common as mc

    wall = [0.0]

    def jumping_wall() -> float:
        wall[0] += 1e6
        return wall[0]

    monkeypatch.setattr(mc.time, "monotonic", jumping_wall)
    t = [0.0]

    def clock() -> float:
        return t[0]

    async def pred() -> bool:
        t[0] += 0.5  # half a vehicle second per poll
        return t[0] >= 5.0

    async def nap(*_a, **_k):
        return None

    monkeypatch.setattr(mc.asyncio, "sleep", nap)
    asyncio.run(mc.wait_until(pred, mc.MissionContext(clock=clock, watched_clock=True), 40.0, "touchdown"))
    assert t[0] == 5.0
    t[0] = 0.0
    with pytest.raises(mc.MissionError, match="touchdown"):
        asyncio.run(mc.wait_until(pred, mc.MissionContext(clock=clock), 40.0, "touchdown"))
