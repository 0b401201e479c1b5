"""Shared fixtures: where the real recordings are, factory fixtures for radars."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def realdata_dir() -> Path:
    """``../shared/realdata`` beside the checkout, or ``$UAVSAR_REALDATA``."""
    env = os.environ.get("UAVSAR_REALDATA")
    return Path(env) if env else REPO.parent / "shared" / "realdata"


@pytest.fixture(scope="session")
def realdata() -> Path:
    """The real TI recordings; a skip saying where they were looked for when they are absent (a
    user's clone has none), a failure instead when ``UAVSAR_REQUIRE_REALDATA=1`` (CI sets it)."""
    path = realdata_dir()
    if not path.is_dir():
        msg = (f"real recordings not found at {path}: set UAVSAR_REALDATA to their folder or lay shared/realdata "
               "beside the checkout")
        if os.environ.get("UAVSAR_REQUIRE_REALDATA") == "1":
            pytest.fail(msg + " (UAVSAR_REQUIRE_REALDATA=1 asks for them)")
        pytest.skip(msg)
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def make_radar():
    from uavsar.radar_config import preset

    return preset


# ---- PX4 SITL (harness.autopilots.px4): --px4 PATH, then PX4_SITL, then px4 on PATH ----
def pytest_addoption(parser):
    parser.addoption("--px4", action="store", default=None, metavar="PATH",
                     help="PX4 SITL: the px4 binary, a build/px4_sitl_default directory or a PX4-Autopilot tree")


@pytest.fixture(scope="session")
def px4_path(request):
    """The PX4 SITL found (``harness.autopilots.px4.discover.Px4Install``), or a skip that says how to point at one."""
    from harness.autopilots.px4.discover import Px4NotFound, find_px4

    try:
        return find_px4(request.config.getoption("--px4"))
    except Px4NotFound as e:
        pytest.skip(str(e))
