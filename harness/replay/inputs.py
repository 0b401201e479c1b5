"""What a replay reads and how it is configured: our flight logs and field logs as one
:class:`ReplayInputs`, the :class:`ReplayConfig`, the replay's errors.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from harness.logs.reader import FlightLogReader, LogWarning
from harness.logs.schema import AdcRecord, LogError, Topic
from uavsar.ego_velocity import EgoSolver, EgoVelocityParams

log = logging.getLogger(__name__)


class ReplayError(LogError):
    """A log that cannot be replayed (no IMU, no radar data, bad configuration)."""


class Px4ReplayUnavailable(ReplayError, NotImplementedError):
    """``--ekf px4`` cannot run here (no usable PX4 install, or a field log)."""


class EkfBackend(str, Enum):
    EMBEDDED = "embedded"
    PX4 = "px4"


@dataclass(frozen=True)
class ReplayConfig:
    """Replay settings.

    ``field_map``: YAML map for field logs (None: the ``calib*.yaml`` beside the bag);
    ``solver`` / ``ego_params``: the ego-velocity solver and its parameters (None: what the flight
    used for our logs -- ``SimConfig.ego_solver`` with the down radar's height, the front radar's
    Doppler resolution and the previous estimate as prior -- and ``BEST_SOLVER`` with the paper's
    thresholds for field logs); ``nominal_distance_m``: flow distance when no range is logged
    (cancels in the EKF, see the module doc); ``seed``: for the solver's random sampling;
    ``landed_at_start``: let the EKF fuse its on-ground pseudo-measurements until the first radar
    scan (None: True for our logs, which start on the ground; False for hand-held field logs);
    ``zero_velocity_updates``: while the radar reports the rig at rest, tell the EKF it is landed;
    ``landed_from_range``: tell the EKF it is landed while the down radar has had no valid range for
    ``landed_range_gap_s`` (the floor echo is inside its minimum range on the feet; None: True for
    our logs with ADC) -- the flight's autopilot knew its landed state from its commander, a replay
    has to infer it; ``score_window_s``: (t0, t1) over which the odometry figures are taken (None:
    the in-flight window inferred from the truth, see :func:`in_flight_window_s`).
    """

    field_map: str | Path | None = None
    solver: EgoSolver | None = None
    ego_params: EgoVelocityParams | None = None
    nominal_distance_m: float = 1.0
    seed: int = 0
    landed_at_start: bool | None = None
    zero_velocity_updates: bool = True
    landed_from_range: bool | None = None
    landed_range_gap_s: float = 0.3
    score_window_s: tuple[float, float] | None = None
    ekf_params: Any = None

    def __post_init__(self) -> None:
        if self.solver is not None:
            object.__setattr__(self, "solver", EgoSolver(getattr(self.solver, "value", self.solver)))
        if not (math.isfinite(self.nominal_distance_m) and self.nominal_distance_m > 0):
            raise ReplayError(f"nominal_distance_m must be > 0, got {self.nominal_distance_m}")
        if not (math.isfinite(self.landed_range_gap_s) and self.landed_range_gap_s > 0):
            raise ReplayError(f"landed_range_gap_s must be > 0, got {self.landed_range_gap_s}")
        if self.score_window_s is not None and not (len(self.score_window_s) == 2
                                                    and self.score_window_s[0] < self.score_window_s[1]):
            raise ReplayError(f"score_window_s must be (t0, t1) with t0 < t1, got {self.score_window_s}")


@dataclass(frozen=True)
class ReplayInputs:
    """What a log provides, in body FRD: IMU, scans (radar frame), mount, optional ADC, truth."""

    source: str
    imu_t_s: np.ndarray
    gyro_B_rad_s: np.ndarray
    accel_B_m_s2: np.ndarray
    scan_t_s: np.ndarray
    scans_N5: tuple[np.ndarray, ...]
    R_BR: np.ndarray
    p_BR_B_m: np.ndarray
    adc: tuple[AdcRecord, ...] = ()
    truth: dict | None = None
    sar_windows: tuple = ()
    sar_points: tuple = ()
    truth_points: tuple = ()
    issues: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------- loading
def is_our_log(path: Path) -> bool:
    return path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").is_file()) or path.suffix == ".db3"


def _load_ours(reader: FlightLogReader) -> ReplayInputs:
    from harness.world.frames import MOUNT_FORWARD

    reader.require([Topic.IMU, Topic.RADAR_FRONT_POINTS],
                   optional=[Topic.RADAR_DOWN_ADC, Topic.TRUTH_ODOMETRY, Topic.SAR_WINDOW])
    d = reader.read()
    imu = d[Topic.IMU.value]
    pts = d[Topic.RADAR_FRONT_POINTS.value]
    truth = None
    odo = d.get(Topic.TRUTH_ODOMETRY.value, [])
    if odo:
        truth = {"t_s": np.array([o.t_s for o in odo]), "p_N": np.array([o.p_N for o in odo]),
                 "v_N": np.array([o.v_N for o in odo]), "q_NB": np.array([o.q_NB_xyzw for o in odo])}
    return ReplayInputs(
        source="flight_log", imu_t_s=np.array([r.t_s for r in imu]),
        gyro_B_rad_s=np.array([r.gyro_B_rad_s for r in imu]).reshape(-1, 3),
        accel_B_m_s2=np.array([r.accel_B_m_s2 for r in imu]).reshape(-1, 3),
        scan_t_s=np.array([p.t_s for p in pts]), scans_N5=tuple(p.points_N5 for p in pts),
        R_BR=np.asarray(MOUNT_FORWARD.R_BR), p_BR_B_m=np.asarray(MOUNT_FORWARD.p_BR_B),
        adc=tuple(d.get(Topic.RADAR_DOWN_ADC.value, [])), truth=truth,
        sar_windows=tuple(d.get(Topic.SAR_WINDOW.value, [])), sar_points=tuple(d.get(Topic.SAR_POINTS.value, [])),
        truth_points=tuple(d.get("/truth/points", [])), issues=reader.issues.as_dict(),
    )


def _load_field(path: Path, cfg: ReplayConfig) -> ReplayInputs:
    from harness.logs.fieldlog import read_field_log

    run = read_field_log(path, cfg.field_map)
    return ReplayInputs(
        source="field_log", imu_t_s=run.imu_t_s, gyro_B_rad_s=run.gyro_B_rad_s, accel_B_m_s2=run.accel_B_m_s2,
        scan_t_s=np.array([s.t_s for s in run.scans]), scans_N5=tuple(s.points_N5 for s in run.scans),
        R_BR=run.R_BR, p_BR_B_m=run.p_BR_B_m,
    )


def load_inputs(path: str | Path, cfg: ReplayConfig = ReplayConfig()) -> ReplayInputs:
    """Read a log for replay (ours or a field log; see the module doc)."""
    path = Path(path)
    if not path.exists():
        raise ReplayError(f"no such log: {path}")
    if is_our_log(path):
        with warnings.catch_warnings():
            warnings.simplefilter("always", LogWarning)
            reader = FlightLogReader(path)
        if Topic.IMU.value in reader.topics:
            if cfg.field_map is not None:
                raise ReplayError(f"--config {cfg.field_map}: a field map does not apply to {path}, our own flight "
                                  "log (its topics and radar mounts are in the log); drop --config")
            return _load_ours(reader)
        if path.suffix == ".mcap" and not (cfg.field_map or field_map_near(path)):
            reader.require([Topic.IMU, Topic.RADAR_FRONT_POINTS])  # raises MissingTopicError
    return _load_field(path, cfg)


def field_map_near(path: Path) -> bool:
    from harness.logs.fieldlog import find_field_map

    return find_field_map(path) is not None
