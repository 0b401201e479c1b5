"""Ending a run's MAVSDK calls before the SDK goes (harness.autopilots.mavsdk_calls, harness.autopilots.px4.session.tear_down).

A fake SDK and a fake lockstep thread stand in for MAVSDK and the PX4 bridge (the code under test
is the teardown order around them). The blocking call is a ``time.sleep`` in the loop's default
executor, as ``mavsdk.asyncio`` runs its native calls.
"""

from __future__ import annotations

import asyncio
import threading
import time

from harness.autopilots.mavsdk_calls import drain_call_executor, install_call_executor
from harness.autopilots.px4.session import tear_down


class FakeSdk:
    """Test fake of ``Mavsdk``: records whether a blocking call was still running at ``destroy()``."""

    def __init__(self) -> None:
        self.in_call = threading.Event()
        self.destroyed_during_call: bool | None = None

    def blocking_land(self, seconds: float) -> str:
        self.in_call.set()
        try:
            time.sleep(seconds)
            return "COMMAND_TIMEOUT"
        finally:
            self.in_call.clear()

    def destroy(self) -> None:
        self.destroyed_during_call = self.in_call.is_set()


class FakeLockstep(threading.Thread):
    """Test fake of the lockstep thread: runs until its stop event."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.stop_event = threading.Event()

    def run(self) -> None:
        self.stop_event.wait()


class FakeBridge:
    closed = False

    def close(self) -> None:
        self.closed = True


async def _mission_landing_in_finally(sdk: FakeSdk) -> None:
    """A mission cancelled mid-flight whose ``finally`` lands through a blocking SDK call."""
    try:
        await asyncio.sleep(3600)
    finally:
        await asyncio.get_running_loop().run_in_executor(None, sdk.blocking_land, 0.6)


def test_tear_down_lets_a_blocking_call_return_before_destroying_the_sdk():
    async def run() -> tuple[FakeSdk, FakeBridge, float]:
        executor = install_call_executor()
        sdk, bridge, thread = FakeSdk(), FakeBridge(), FakeLockstep()
        thread.start()
        task = asyncio.create_task(_mission_landing_in_finally(sdk))
        await asyncio.sleep(0.05)
        task.cancel()  # the flight failed: the mission is cancelled and lands in its finally
        await asyncio.sleep(0.05)
        assert sdk.in_call.is_set()
        t0 = time.monotonic()
        await tear_down([task], thread, 1.0, sdk, None, bridge, executor=executor)
        return sdk, bridge, time.monotonic() - t0

    sdk, bridge, dt = asyncio.run(run())
    assert sdk.destroyed_during_call is False and bridge.closed
    assert dt < 5.0


def test_drain_reports_a_call_still_blocked_at_its_deadline():
    async def run() -> bool:
        executor = install_call_executor()
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(None, time.sleep, 1.0)
        await asyncio.sleep(0.05)
        ok = await drain_call_executor(executor, timeout_s=0.2)
        await fut
        return ok

    assert asyncio.run(run()) is False
