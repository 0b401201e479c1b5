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
from uavsar.measurements import RadarAiding

log = logging.getLogger(__name__)


class ReplayError(LogError):
    """A log that cannot be replayed (no IMU, no radar data, bad configuration)."""


class Px4ReplayUnavailable(ReplayError, NotImplementedError):
    """``--ekf px4`` cannot run here (no usable PX4 install, or a field log)."""


class EkfBackend(str, Enum):
    EMBEDDED = "embedded"
    PX4 = "px4"


Aiding = RadarAiding
"""How the front radar's ego-velocity reaches the EKF (`uavsar.measurements.RadarAiding`)."""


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
    aiding: Aiding | None = None
    """None: ``VELOCITY`` where the log has no down-looking range (no down-radar ADC), else ``FLOW``."""
    scan_trigger_lag: int | None = None
    """Which hardware trigger a field log's scan belongs to (:func:`scan_validity_times`); None:
    the replay calibrates it (0, 1 or 2 triggers back, the one whose radar-velocity NIS is least,
    as rio's filter calibrates the radar's time offset)."""
    align_s: float = 1.0
    """Velocity aiding: the first ``align_s`` of IMU data, the rig still, give the initial attitude
    (gravity), the gyro bias and the IMU's noise (see :func:`imu_noise_from_still`)."""

    def __post_init__(self) -> None:
        if self.aiding is not None:
            try:
                object.__setattr__(self, "aiding", Aiding(getattr(self.aiding, "value", self.aiding)))
            except ValueError:
                raise ReplayError(f"aiding {self.aiding!r}: use {' or '.join(a.value for a in Aiding)}") from None
        if self.scan_trigger_lag is not None and self.scan_trigger_lag not in (0, 1, 2):
            raise ReplayError(f"scan_trigger_lag must be 0, 1 or 2, got {self.scan_trigger_lag}")
        if not (math.isfinite(self.align_s) and self.align_s > 0):
            raise ReplayError(f"align_s must be > 0, got {self.align_s}")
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
    scan_valid_t_s: np.ndarray | None = None
    """Time each scan's velocity is valid at (field logs with a hardware trigger: the trigger plus
    half the scan's exposure, :func:`scan_validity_times`); None: ``scan_t_s``."""
    trigger_t_s: np.ndarray | None = None
    """The radar's hardware-trigger times (field logs that record them)."""
    radar_frame_s: float = float("nan")
    radar_rate_hz: float = float("nan")
    trigger_lag: int | None = None
    """Which trigger ``scan_valid_t_s`` took: 0 the last before the scan arrived, 1 the one before."""
    trigger_lag_nis: dict | None = None
    """The median radar-velocity NIS of each lag tried (``harness.replay.run.calibrate_trigger_lag``)."""
    adc: tuple[AdcRecord, ...] = ()
    truth: dict | None = None
    sar_windows: tuple = ()
    sar_points: tuple = ()
    truth_points: tuple = ()
    issues: dict = field(default_factory=dict)
    field_run: Any = None
    """The :class:`harness.logs.fieldlog.FieldRun` a field log was read as (its clocks, barometer and
    trigger stamps, which the PX4 replay needs); None for our own logs."""


STILL_GYRO_MAX_RAD_S = 0.05
"""The alignment second counts as still if no gyro axis deviates from its mean by more than this
(rms) and ..."""
STILL_ACCEL_MAX_M_S2 = 0.5
"""... no accelerometer axis by more than this (rms): a hand held still, a vehicle on its feet with
motors off. Otherwise the replay says so in its issues (the attitude is then the mean's, still
gravity's direction to a few degrees)."""


@dataclass(frozen=True)
class ImuNoise:
    """The IMU over the alignment window: white-noise densities ``std * sqrt(dt)`` (the per-sample
    standard deviation of a white sequence sampled every ``dt`` is ``N / sqrt(dt)``), the mean rate
    (the gyro bias at rest) and whether the window was still."""

    gyro_rad_s_rt_hz: float
    accel_m_s2_rt_hz: float
    gyro_mean_rad_s: tuple[float, float, float]
    accel_std_m_s2: tuple[float, float, float]
    gyro_std_rad_s: tuple[float, float, float]
    rate_hz: float
    n: int
    still: bool


def imu_noise_from_still(t_s: np.ndarray, gyro_B_rad_s: np.ndarray, accel_B_m_s2: np.ndarray,
                         duration_s: float = 1.0) -> ImuNoise:
    """Estimate the IMU's white noise and gyro bias over its first ``duration_s`` (see :class:`ImuNoise`)."""
    t = np.asarray(t_s, float)
    sel = t <= t[0] + duration_s
    if sel.sum() < 3:
        raise ReplayError(f"{int(sel.sum())} IMU samples in the first {duration_s} s: too few to align on")
    g, a = np.asarray(gyro_B_rad_s, float)[sel], np.asarray(accel_B_m_s2, float)[sel]
    dt = float(np.median(np.diff(t[sel])))
    gs, as_ = g.std(axis=0), a.std(axis=0)
    still = bool(gs.max() <= STILL_GYRO_MAX_RAD_S and as_.max() <= STILL_ACCEL_MAX_M_S2)
    return ImuNoise(gyro_rad_s_rt_hz=float(np.sqrt(np.mean(gs**2) * dt)),
                    accel_m_s2_rt_hz=float(np.sqrt(np.mean(as_**2) * dt)),
                    gyro_mean_rad_s=tuple(float(x) for x in g.mean(axis=0)),
                    accel_std_m_s2=tuple(float(x) for x in as_), gyro_std_rad_s=tuple(float(x) for x in gs),
                    rate_hz=1.0 / dt if dt > 0 else float("nan"), n=int(sel.sum()), still=still)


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
    scan_t = np.array([s.t_s for s in run.scans])
    trig = np.asarray(run.log.trigger_t_s, float)
    lag = cfg.scan_trigger_lag if cfg.scan_trigger_lag is not None else 0
    return ReplayInputs(
        source="field_log", imu_t_s=run.imu_t_s, gyro_B_rad_s=run.gyro_B_rad_s, accel_B_m_s2=run.accel_B_m_s2,
        scan_t_s=scan_t, scans_N5=tuple(s.points_N5 for s in run.scans),
        R_BR=run.R_BR, p_BR_B_m=run.p_BR_B_m,
        scan_valid_t_s=scan_validity_times(scan_t, trig, run.field_map.radar_frame_s, run.field_map.radar_rate_hz, lag)
        if trig.size else None,
        trigger_t_s=trig if trig.size else None, radar_frame_s=run.field_map.radar_frame_s,
        radar_rate_hz=run.field_map.radar_rate_hz, trigger_lag=lag if trig.size else None, field_run=run,
    )


def scan_validity_times(scan_t_s: np.ndarray, trigger_t_s: np.ndarray, frame_s: float, rate_hz: float,
                        lag: int = 0) -> np.ndarray:
    """The time each scan's Doppler is valid at: its hardware trigger plus half the exposure
    ``frame_s``. The trigger is the last one before the scan arrived (within one scan period),
    or with ``lag`` = k the k-th before that one (a radar that outputs frame N while it measures
    frame N + k: the TI demo firmware's processing and UART output run one frame behind the
    chirps); scans with no such trigger keep their arrival time less the median trigger-to-mid-scan
    delay of the others (their own arrival time when the log has no trigger)."""
    t = np.asarray(scan_t_s, float)
    trig = np.sort(np.asarray(trigger_t_s, float))
    if trig.size == 0 or t.size == 0:
        return t.copy()
    half = 0.5 * frame_s if math.isfinite(frame_s) and frame_s > 0 else 0.0
    period = 1.0 / rate_hz if math.isfinite(rate_hz) and rate_hz > 0 else 0.1
    j = np.searchsorted(trig, t, side="right") - 1
    ok = j >= 0
    delay = np.full(t.size, np.inf)
    delay[ok] = t[ok] - trig[j[ok]]
    ok &= delay < period
    jl = j - int(lag)
    ok &= jl >= 0
    out = t.copy()
    out[ok] = trig[jl[ok]] + half
    if ok.any() and not ok.all():
        out[~ok] = t[~ok] - float(np.median(t[ok] - out[ok]))
    return out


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
