"""Field logs: ROS 1 / ROS 2 bags of ti_mmwave_rospkg-style radar scans and an IMU.

The bag itself is read by :func:`radar_emulator.realdata.read_ti_mmwave_bag` (ROS 1 ``.bag``,
ROS 2 folders and ``.mcap`` through ``rosbags.highlevel.AnyReader``); this module adds the
**field map**, a small YAML that says which topics to read and where the radar sits, in the
format of ``calib_ti_mmwave_rospkg.yaml`` plus two optional keys::

    topic_imu: "/sensor_platform/imu"            # sensor_msgs/Imu
    topic_radar_scan: "/ti_mmwave/radar_scan_pcl" # sensor_msgs/PointCloud2 (x, y, z, intensity, velocity)
    topic_radar_trigger: "/sensor_platform/radar_right/trigger"   # optional std_msgs/Header
    topic_baro: "/sensor_platform/baro"   # optional sensor_msgs/FluidPressure [Pa]; null: none
    l_b_r_x: 0.03   # radar origin in the body (IMU) frame [m]
    l_b_r_y: 0.03
    l_b_r_z: -0.06
    q_b_r_x: ...    # rotation radar -> body, scalar last
    q_b_r_y: ...
    q_b_r_z: ...
    q_b_r_w: ...
    radar_frame_ms: 18.5
    radar_rate: 10
    imu_axes: flu   # optional: the IMU / body axes, flu (ROS REP 103, default) or frd
    time_source: record   # optional: record (bag record time, default) or header
    extrinsics_axes: rio  # optional: the radar frame q_b_r_* is given in: rio (default) or cloud

Without ``topic_baro`` the bag's one sensor_msgs/FluidPressure topic is the barometer when it has
exactly one (:attr:`FieldLog.baro_note <radar_emulator.realdata.FieldLog>` says so); ``topic_baro:
null`` reads none. Only the PX4 replay uses it (ekf2's height reference).

``l_b_r_*`` / ``q_b_r_*`` are the rio project's calibration format (``ekf_rio``), and rio gives
them for *its* radar frame, not the cloud's: its ego-velocity estimator (``reve``,
``pcl2msgToPcl``) turns every ti_mmwave_rospkg point ``(x, y, z)`` into ``(-y, x, z)`` (x to the
right of the boresight, y along it) before the extrinsics apply. ``extrinsics_axes: rio`` (the
default, so rio's own files work as they are) reads them so: the cloud -> body rotation is
``R_BR = R(q_b_r) R_z(90 deg)``. ``cloud``: the quaternion maps the cloud's own axes (x boresight,
y left, z up) into the body. The demo bag's velocities agree with its IMU only the rio way
(``docs/logs.md``).

The body frame of such a rig is the IMU's (``base_link``, FLU in ROS). :func:`read_field_log`
returns everything in **body FRD** (the autopilot boundary, docs/conventions.md):
``accel_B = C acc_F``, ``gyro_B = C gyro_F``, ``R_BR = C R_FR``, ``p_BR_B = C p_FR_F`` with
``C = diag(1, -1, -1)`` (FLU -> FRD).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from harness.logs.reader import MissingTopicError
from harness.logs.schema import LogError
from radar_emulator.realdata import (
    BagTime,
    FieldLog,
    RealDataError,
    read_calibration,
    read_ti_mmwave_bag,
    read_yaml_mapping,
)

__all__ = ["FIELD_MAP_KEYS", "BodyAxes", "ExtrinsicsAxes", "FieldMap", "FieldRun", "find_field_map", "read_field_log", "read_field_map"]

_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
_RZ_90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""rio's radar frame from the ti_mmwave_rospkg cloud's: ``p_rio = (-y, x, z) = R_z(90 deg) p_cloud``."""


class ExtrinsicsAxes(str, Enum):
    """The radar frame a field map's ``q_b_r_*`` is given in (see the module docstring)."""

    RIO = "rio"
    CLOUD = "cloud"


class BodyAxes(str, Enum):
    """Axes of the IMU / body frame of a field rig."""

    FLU = "flu"
    FRD = "frd"


@dataclass(frozen=True)
class FieldMap:
    """Topic names and radar extrinsics of a field log (see the module docstring).

    ``p_BR_m`` (3,) and ``R_BR`` (3, 3): radar origin and radar (the cloud's axes) -> body rotation in
    the rig's own body axes ``body_axes``; ``extrinsics_axes`` says how ``q_b_r_*`` was read;
    ``baro_topic`` the barometer named (None: none named), ``find_baro`` look for one by type when
    none is named (the map has no ``topic_baro`` key at all).
    """

    imu_topic: str
    radar_topic: str
    trigger_topic: str | None
    p_BR_m: np.ndarray
    R_BR: np.ndarray
    body_axes: BodyAxes = BodyAxes.FLU
    time_source: BagTime = BagTime.RECORD
    radar_frame_s: float = float("nan")
    radar_rate_hz: float = float("nan")
    extrinsics_axes: ExtrinsicsAxes = ExtrinsicsAxes.RIO
    baro_topic: str | None = None
    find_baro: bool = True

    def __post_init__(self) -> None:
        if not (self.imu_topic and self.radar_topic):
            raise LogError("field map needs topic_imu and topic_radar_scan")
        R = np.asarray(self.R_BR, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise LogError(f"field map R_BR must be a rotation matrix, got {R!r}")
        if np.asarray(self.p_BR_m).shape != (3,):
            raise LogError(f"field map p_BR_m must have shape (3,), got {np.asarray(self.p_BR_m).shape}")


FIELD_MAP_KEYS = (
    "topic_imu", "topic_radar_scan", "topic_radar_trigger", "topic_baro",
    "l_b_r_x", "l_b_r_y", "l_b_r_z", "q_b_r_x", "q_b_r_y", "q_b_r_z", "q_b_r_w",
    "radar_frame_ms", "radar_rate", "imu_axes", "time_source", "extrinsics_axes",
)
"""Every key a field map may have (the module docstring); any other is refused, so a misspelt
optional key (``imu_axis: frd``) is not silently left at its default."""


def read_field_map(path: str | Path) -> FieldMap:
    """Read a field-map YAML (``calib_ti_mmwave_rospkg.yaml`` works as it is).

    Raises LogError naming the file and the key: a missing, unreadable or oversized file
    (`radar_emulator.realdata.MAX_YAML_BYTES`), text that is not a YAML mapping, a key not in
    `FIELD_MAP_KEYS`, missing topics or extrinsics, or a bad value.
    """
    path = Path(path)
    try:
        doc = read_yaml_mapping(path, "field map")
        unknown = [k for k in doc if k not in FIELD_MAP_KEYS]
        if unknown:
            raise LogError(f"{path.name}: unknown key {unknown[0][:60]!r} (allowed: {', '.join(FIELD_MAP_KEYS)})")
        cal = read_calibration(path)
    except RealDataError as e:
        raise LogError(str(e)) from None
    for key in ("imu_axes", "time_source", "extrinsics_axes"):
        if key in doc and not isinstance(doc[key], str):
            raise LogError(f"{path.name}: {key}: expected a string, got {type(doc[key]).__name__}")
    try:
        axes = BodyAxes(str(doc.get("imu_axes", "flu")).lower())
        ts = BagTime(str(doc.get("time_source", "record")).lower())
        ext = ExtrinsicsAxes(str(doc.get("extrinsics_axes", "rio")).lower())
    except ValueError as e:
        raise LogError(f"{path.name}: {str(e)[:200]}") from None
    imu, radar = doc.get("topic_imu"), doc.get("topic_radar_scan")
    if not imu or not radar:
        raise LogError(f"{path.name}: needs topic_imu and topic_radar_scan, has {sorted(k for k in doc if k.startswith('topic_'))}")
    baro = doc.get("topic_baro") or None
    return FieldMap(imu_topic=str(imu), radar_topic=str(radar), trigger_topic=doc.get("topic_radar_trigger"),
                    p_BR_m=cal.p_BR_B, R_BR=cal.R_BR @ _RZ_90 if ext is ExtrinsicsAxes.RIO else cal.R_BR,
                    body_axes=axes, time_source=ts, radar_frame_s=cal.radar_frame_s, radar_rate_hz=cal.radar_rate_hz,
                    extrinsics_axes=ext, baro_topic=None if baro is None else str(baro), find_baro="topic_baro" not in doc)


def find_field_map(bag: str | Path) -> Path | None:
    """The field map beside a bag: ``<bag stem>.yaml``, else the only ``calib*.yaml`` in its folder."""
    bag = Path(bag)
    folder = bag if bag.is_dir() else bag.parent
    own = bag.with_suffix(".yaml")
    if own.is_file() and own != bag:
        return own
    cands = sorted(folder.glob("calib*.yaml"))
    return cands[0] if len(cands) == 1 else None


@dataclass(frozen=True)
class FieldRun:
    """A field log in body FRD: IMU ``t_s`` (K,), ``gyro_B_rad_s`` / ``accel_B_m_s2`` (K, 3);
    radar ``scans`` (radar frame), ``R_BR`` radar -> body FRD, ``p_BR_B_m`` radar origin in body
    FRD; ``log`` the underlying :class:`FieldLog`."""

    log: FieldLog
    field_map: FieldMap
    imu_t_s: np.ndarray
    gyro_B_rad_s: np.ndarray
    accel_B_m_s2: np.ndarray
    R_BR: np.ndarray
    p_BR_B_m: np.ndarray

    @property
    def scans(self):
        return self.log.scans


def read_field_log(path: str | Path, field_map: FieldMap | str | Path | None = None) -> FieldRun:
    """Read a ROS 1 / ROS 2 field bag with its field map (found beside the bag when None).

    Raises
    ------
    MissingTopicError
        The radar or IMU topic is not in the bag (the message lists the topics present).
    LogError
        No field map, an unreadable bag, no IMU samples or no radar scans.
    """
    path = Path(path)
    if field_map is None:
        found = find_field_map(path)
        if found is None:
            raise LogError(f"{path.name}: no field map given and none beside the bag (calib*.yaml)")
        field_map = found
    fmap = field_map if isinstance(field_map, FieldMap) else read_field_map(field_map)
    try:
        log = read_ti_mmwave_bag(path, radar_topic=fmap.radar_topic, imu_topic=fmap.imu_topic,
                                 trigger_topic=fmap.trigger_topic, time_source=fmap.time_source,
                                 baro_topic=fmap.baro_topic, find_baro=fmap.find_baro)
    except RealDataError as e:
        cls = MissingTopicError if "no topic" in str(e) else LogError
        raise cls(str(e)) from None
    if log.imu.t_s.size == 0 or log.n_scans == 0:
        raise LogError(f"{path.name}: {log.imu.t_s.size} IMU samples and {log.n_scans} radar scans; need both")
    C = _FLU_TO_FRD if fmap.body_axes is BodyAxes.FLU else np.eye(3)
    return FieldRun(
        log=log, field_map=fmap, imu_t_s=log.imu.t_s, gyro_B_rad_s=log.imu.gyro_rad_s @ C.T,
        accel_B_m_s2=log.imu.accel_m_s2 @ C.T, R_BR=C @ np.asarray(fmap.R_BR), p_BR_B_m=C @ np.asarray(fmap.p_BR_m),
    )
