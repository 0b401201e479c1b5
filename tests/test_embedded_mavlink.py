"""The real MAVSDK client (mavsdk 4.1.0, native asyncio API) flies the embedded autopilot.

The physics runs in a thread (``PacedPhysics``, a test helper) on the same truth-aided loop as
tests/test_embedded_control.py, paced at a multiple of real time; the MAVSDK script waits in
wall time exactly as a mission does against PX4.
"""

from __future__ import annotations

import asyncio
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_embedded_control import TruthAidedLoop  # noqa: E402

from harness.autopilots.embedded.mavlink_face import attach_mavlink, global_to_local, local_to_global  # noqa: E402
from harness.world.vehicle import GeoOrigin  # noqa: E402

mavsdk = pytest.importorskip("mavsdk.asyncio", reason="mavsdk>=4 (native asyncio API) is required")


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class PacedPhysics:
    """Test helper: steps a :class:`TruthAidedLoop` in a thread at ``speed`` x real time."""

    def __init__(self, loop: TruthAidedLoop, speed: float = 2.0) -> None:
        self.loop = loop
        self.speed = speed
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        try:
            t0 = time.monotonic()
            dt = self.loop.vehicle.dt_s
            k = 0
            while not self._stop.is_set():
                self.loop.step()
                k += 1
                ahead = k * dt / self.speed - (time.monotonic() - t0)
                if ahead > 0.002:
                    time.sleep(ahead)
        except BaseException as e:  # surfaced by the test
            self.error = e

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(5.0)


def test_geodetic_round_trip():
    o = GeoOrigin()
    p = np.array([12.3, -4.5, -1.5])
    lat, lon, alt = local_to_global(p, o)
    np.testing.assert_allclose(global_to_local(lat, lon, alt, o), p, atol=1e-6)
    assert abs(alt - (o.alt_m + 1.5)) < 1e-9


async def _wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.05):
    async def loop():
        while True:
            v = await pred()
            if v:
                return v
            await asyncio.sleep(poll_s)
    try:
        return await asyncio.wait_for(loop(), timeout_s)
    except asyncio.TimeoutError:
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}") from None


@pytest.mark.flight
def test_mavsdk_client_flies_the_embedded_autopilot():
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    port = free_udp_port()
    loop = TruthAidedLoop(seed=7)
    ap = loop.ap
    face = attach_mavlink(ap, f"udpout:127.0.0.1:{port}")
    speed = 2.0

    async def mission():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "no autopilot seen"
            tel, act, off, par = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system), ParamAsync(system)

            async def healthy():
                h = await tel.health()
                return h.is_local_position_ok and h.is_armable and h.is_home_position_ok is not None
            await _wait_for(healthy, 10.0, "health (local position, armable)")
            await par.set_param_float("MIS_TAKEOFF_ALT", 1.5)
            assert abs(await par.get_param_float("MIS_TAKEOFF_ALT") - 1.5) < 1e-6
            await act.arm()
            await _wait_for(tel.armed, 3.0, "armed")
            await act.takeoff()

            async def hovering():
                pos = await tel.position()
                return (await tel.flight_mode()) == FlightMode.HOLD and pos.relative_altitude_m > 1.4
            await _wait_for(hovering, 15.0, "take-off complete (HOLD at 1.5 m)")
            h = await tel.health()
            assert h.is_home_position_ok

            await off.set_velocity_ned(VelocityNedYaw(0.0, 0.5, 0.0, 0.0))
            await off.start()
            await _wait_for(lambda: _eq(tel.flight_mode, FlightMode.OFFBOARD), 3.0, "OFFBOARD mode")
            await asyncio.sleep(4.0 / speed)
            v = await tel.velocity_ned()
            assert abs(v.east_m_s - 0.5) < 0.1, v.east_m_s
            await off.stop()  # PX4: offboard stop switches to HOLD
            await _wait_for(lambda: _eq(tel.flight_mode, FlightMode.HOLD), 3.0, "HOLD after offboard stop")
            await asyncio.sleep(1.0 / speed)
            await act.hold()
            await act.land()
            await _wait_for(lambda: _eq(tel.flight_mode, FlightMode.LAND), 3.0, "LAND mode")

            async def disarmed():
                return not await tel.armed()
            await _wait_for(disarmed, 20.0, "touch-down and disarm")
            assert (await tel.landed_state()) == LandedState.ON_GROUND

    try:
        with PacedPhysics(loop, speed=speed) as phys:
            asyncio.run(asyncio.wait_for(mission(), 60.0))
        assert phys.error is None, phys.error
    finally:
        ap.close()
    names = [e for _, e in ap.events]
    assert "mode HOLD -> TAKEOFF" in names and "mode OFFBOARD -> HOLD" in names and "disarmed" in names
    assert face.received.get("SET_POSITION_TARGET_LOCAL_NED", 0) > 10
    assert max(loop.log_tilt) < np.radians(15)


async def _eq(getter, value) -> bool:
    return (await getter()) == value
