"""The threads behind mavsdk 4's asyncio API, and ending them before the SDK is destroyed.

``mavsdk.asyncio`` runs every blocking call of the native library (``action.land()``,
``offboard.start()``, ...) with ``loop.run_in_executor(None, ...)``. Cancelling the awaiting task
does not stop that thread: it returns when MAVSDK's own command timeout expires (a second or
two). If ``Mavsdk.destroy()`` runs while such a call is still inside the library, the call never
returns, and ``asyncio.run`` then waits for the executor for ever: a flight whose simulation
failed mid-mission (the mission's ``finally`` was landing) hung for minutes instead of reporting
the error. So a run installs its own default executor (`install_call_executor`) and, on the way
out, lets the calls in it return before it destroys the SDK (`drain_call_executor`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from concurrent.futures import ThreadPoolExecutor

log = logging.getLogger(__name__)

MAVSDK_CALL_DRAIN_S = 15.0
"""How long a run waits for blocking MAVSDK calls to return before it destroys the SDK [s] (their
own timeouts are 0.5-3 s; a call that takes longer is reported, and the SDK destroyed anyway)."""


def install_call_executor(max_workers: int = 8) -> ThreadPoolExecutor:
    """A fresh default executor for the running loop (the one ``mavsdk.asyncio`` calls go to)."""
    executor = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="mavsdk-call")
    asyncio.get_running_loop().set_default_executor(executor)
    return executor


async def drain_call_executor(executor: ThreadPoolExecutor, timeout_s: float = MAVSDK_CALL_DRAIN_S) -> bool:
    """Refuse new calls, drop queued ones, and wait up to ``timeout_s`` for the running ones.

    Returns True when every worker thread has ended; False (and a warning naming the threads)
    when some call is still blocked at the deadline.
    """
    executor.shutdown(wait=False, cancel_futures=True)
    threads = list(getattr(executor, "_threads", ()))
    deadline = time.monotonic() + timeout_s
    while any(t.is_alive() for t in threads) and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    alive = [t.name for t in threads if t.is_alive()]
    if alive:
        log.warning("MAVSDK calls still blocked after %.0f s in %s; destroying the SDK anyway", timeout_s, ", ".join(alive))
    return not alive
