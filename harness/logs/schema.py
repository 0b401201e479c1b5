"""Message definitions of the flight log: topics, the custom ``uavsar_msgs`` types, typed records.

Every message is a ROS 2 message type serialised as CDR (``rosbags``' type store, no ROS install),
so the log opens in Foxglove and with ``ros2 bag`` (storage ``mcap``). Standard types come from the
ROS 2 Humble store; three custom types are registered from the ``.msg`` texts below
(:data:`CUSTOM_MSGS`):

- ``uavsar_msgs/msg/RadarCube``: one raw ADC frame ``adc_CVS`` (chirp loops C, virtual channels V,
  samples S) as int16 I/Q interleaved, C order ``(C, V, S, 2)`` with I first, plus the chirp
  profile needed to process it.
- ``uavsar_msgs/msg/OpticalFlow``: the flow sent to the autopilot (PX4 HIL_OPTICAL_FLOW semantics,
  :class:`uavsar.measurements.FlowMeasurement`), with the radar velocity it was made from.
- ``uavsar_msgs/msg/SarWindow``: the synthetic-array gate's decision on one window.

The map of a pass (``/map/unet``, ``/map/cfar``, ``/map/lidar``) is the standard
``nav_msgs/msg/OccupancyGrid`` in the scene's world frame (``world_enu``), written once at the end.

Time: every message is stamped with simulation time in nanoseconds (MCAP ``log_time`` and the
header stamp; ``docs/conventions.md``); wall-clock time goes into ``publish_time``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from functools import lru_cache

import numpy as np

from uavsar.measurements import FlowMeasurement, RangeMeasurement


class LogError(ValueError):
    """A flight log that cannot be written or read (bad input, unreadable file, bad layout)."""


class Topic(str, Enum):
    """Topics of our flight logs."""

    IMU = "/imu"
    RADAR_FRONT_POINTS = "/radar/front/points"
    RADAR_DOWN_POINTS = "/radar/down/points"
    RADAR_FRONT_ADC = "/radar/front/adc"
    RADAR_DOWN_ADC = "/radar/down/adc"
    FLOW = "/aiding/flow"
    RANGE = "/aiding/range"
    TRUTH_ODOMETRY = "/truth/odometry"
    AUTOPILOT_ODOMETRY = "/autopilot/odometry"
    SAR_IMAGE = "/sar/image"
    SAR_POINTS = "/sar/points"
    SAR_WINDOW = "/sar/window"
    MAP_UNET = "/map/unet"
    MAP_CFAR = "/map/cfar"
    MAP_LIDAR = "/map/lidar"
    TRUTH_PATH = "/truth/path"
    AUTOPILOT_PATH = "/autopilot/path"
    CHECKS = "/checks"


class MsgType(str, Enum):
    """ROS 2 message types used by the log."""

    IMU = "sensor_msgs/msg/Imu"
    POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
    RANGE = "sensor_msgs/msg/Range"
    ODOMETRY = "nav_msgs/msg/Odometry"
    IMAGE = "sensor_msgs/msg/Image"
    RADAR_CUBE = "uavsar_msgs/msg/RadarCube"
    OPTICAL_FLOW = "uavsar_msgs/msg/OpticalFlow"
    SAR_WINDOW = "uavsar_msgs/msg/SarWindow"
    OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
    PATH = "nav_msgs/msg/Path"
    STRING = "std_msgs/msg/String"


TOPIC_TYPES: dict[Topic, MsgType] = {
    Topic.IMU: MsgType.IMU,
    Topic.RADAR_FRONT_POINTS: MsgType.POINTCLOUD2,
    Topic.RADAR_DOWN_POINTS: MsgType.POINTCLOUD2,
    Topic.RADAR_FRONT_ADC: MsgType.RADAR_CUBE,
    Topic.RADAR_DOWN_ADC: MsgType.RADAR_CUBE,
    Topic.FLOW: MsgType.OPTICAL_FLOW,
    Topic.RANGE: MsgType.RANGE,
    Topic.TRUTH_ODOMETRY: MsgType.ODOMETRY,
    Topic.AUTOPILOT_ODOMETRY: MsgType.ODOMETRY,
    Topic.SAR_IMAGE: MsgType.IMAGE,
    Topic.SAR_POINTS: MsgType.POINTCLOUD2,
    Topic.SAR_WINDOW: MsgType.SAR_WINDOW,
    Topic.MAP_UNET: MsgType.OCCUPANCY_GRID,
    Topic.MAP_CFAR: MsgType.OCCUPANCY_GRID,
    Topic.MAP_LIDAR: MsgType.OCCUPANCY_GRID,
    Topic.TRUTH_PATH: MsgType.PATH,
    Topic.AUTOPILOT_PATH: MsgType.PATH,
    Topic.CHECKS: MsgType.STRING,
}
"""The message type each of our topics carries."""

RADAR_CUBE_MSG = """\
# One raw ADC frame of an FMCW radar (uavsar flight log).
# data: int16, I/Q interleaved, C order (n_chirps, n_channels, n_samples, 2), I first;
# virtual channel v = tx * n_rx + rx, TX in TDM firing order. header.stamp: start of the first chirp
# (simulation time). The chirp profile is the radar's (uavsar.radar_config.ChirpConfig), SI units.
std_msgs/Header header
string radar_name
uint32 n_chirps
uint32 n_channels
uint32 n_samples
uint32 n_tx
uint32 n_rx
float64 start_freq_hz
float64 slope_hz_per_s
float64 sample_rate_hz
float64 idle_time_s
float64 ramp_end_time_s
float64 adc_start_time_s
float64 frame_period_s
int16[] data
"""

OPTICAL_FLOW_MSG = """\
# Radar-derived optical flow sent to the autopilot (PX4 HIL_OPTICAL_FLOW semantics, body FRD).
# integrated_x/y: flow angles about body x/y over integration_time_s (PX4 v1.15 signs);
# integrated_*gyro: gyro integrals over the same interval; quality 0 (bad) .. 255;
# distance_m: distance to the surface along the sensor axis (NaN when unknown);
# velocity_body: the radar velocity estimate the flow was made from, body FRD [m/s] (NaN if none).
std_msgs/Header header
float64 integration_time_s
float64 integrated_x_rad
float64 integrated_y_rad
float64 integrated_xgyro_rad
float64 integrated_ygyro_rad
float64 integrated_zgyro_rad
uint8 quality
float64 distance_m
bool valid
string reason
geometry_msgs/Vector3 velocity_body
"""

SAR_WINDOW_MSG = """\
# Decision of the synthetic-array motion gate on one window of radar frames.
# accepted: the window is imaged; reason: the rejection reasons (comma separated), empty if accepted.
std_msgs/Header header
bool accepted
string reason
float64 t_start_s
float64 t_end_s
uint32 n_frames
"""

CUSTOM_MSGS: dict[MsgType, str] = {
    MsgType.RADAR_CUBE: RADAR_CUBE_MSG,
    MsgType.OPTICAL_FLOW: OPTICAL_FLOW_MSG,
    MsgType.SAR_WINDOW: SAR_WINDOW_MSG,
}
"""``.msg`` texts of the custom types, registered in :func:`typestore`."""

POINT_FIELDS: tuple[str, ...] = ("x", "y", "z", "velocity", "snr")
"""PointCloud2 fields of radar detections (float32 each, point_step 20): the ``points_N5`` columns
``[x, y, z, radial_velocity_m_s, snr_db]`` in the radar frame."""


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Humble type store of ``rosbags`` with the ``uavsar_msgs`` types registered."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in CUSTOM_MSGS.items():
        types.update(get_types_from_msg(text, name.value))
    store.register(types)
    return store


def msgdef(msgtype: MsgType | str) -> str:
    """The ``ros2msg`` schema text of a type with its dependencies (MCAP schema data)."""
    return typestore().generate_msgdef(MsgType(msgtype).value, ros_version=2)[0]


# --------------------------------------------------------------------------------------------
# Typed records (what FlightLogReader yields)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuRecord:
    """IMU sample: ``accel_B_m_s2`` (3,), ``gyro_B_rad_s`` (3,) in body FRD; ``q_NB_xyzw`` (4,)
    scalar last, or None when the message gives no orientation (all-zero quaternion / cov -1)."""

    t_s: float
    accel_B_m_s2: np.ndarray
    gyro_B_rad_s: np.ndarray
    q_NB_xyzw: np.ndarray | None


@dataclass(frozen=True)
class PointsRecord:
    """Point cloud: ``points_N5`` = ``[x, y, z, radial_velocity_m_s, snr_db]`` in ``frame_id``."""

    topic: str
    t_s: float
    points_N5: np.ndarray
    frame_id: str


@dataclass(frozen=True)
class AdcRecord:
    """Raw ADC frame ``adc_CVS`` (complex64, I + jQ of the int16 words) and its chirp profile."""

    topic: str
    t_s: float
    radar_name: str
    adc_CVS: np.ndarray
    chirp: dict
    """start_freq_hz, slope_hz_per_s, sample_rate_hz, idle_time_s, ramp_end_time_s,
    adc_start_time_s, frame_period_s, n_tx, n_rx."""


@dataclass(frozen=True)
class FlowRecord:
    t_s: float
    flow: FlowMeasurement


@dataclass(frozen=True)
class RangeRecord:
    t_s: float
    range: RangeMeasurement


@dataclass(frozen=True)
class OdometryRecord:
    """Odometry in NED: position ``p_N`` [m], velocity ``v_N`` [m/s] (world axes; see docs/logs.md),
    attitude ``q_NB_xyzw`` (body FRD -> NED, scalar last)."""

    topic: str
    t_s: float
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB_xyzw: np.ndarray
    frame_id: str


@dataclass(frozen=True)
class ImageRecord:
    """A 32FC1 image ``img_RA`` (rows, cols) float32, e.g. a synthetic-array range-angle image."""

    topic: str
    t_s: float
    image: np.ndarray
    frame_id: str


@dataclass(frozen=True)
class SarWindowRecord:
    t_s: float
    accepted: bool
    reason: str
    t_start_s: float
    t_end_s: float
    n_frames: int


@dataclass(frozen=True)
class OccupancyGridRecord:
    """A 2-D occupancy grid (nav_msgs/OccupancyGrid): ``occupancy_YX`` int8 (height rows along y,
    width columns along x; 0..100 percent, -1 unknown), cell side ``resolution_m``, the world
    position of cell (0, 0)'s corner ``origin_xy_m`` (the map's axes are the frame's, no rotation)."""

    topic: str
    t_s: float
    occupancy_YX: np.ndarray
    resolution_m: float
    origin_xy_m: np.ndarray
    frame_id: str


@dataclass(frozen=True)
class PathRecord:
    """A path: poses ``p_T3`` [m] and ``q_T4`` (x, y, z, w) at times ``t_T`` [s] in ``frame_id``."""

    topic: str
    t_s: float
    t_T: np.ndarray
    p_T3: np.ndarray
    q_T4: np.ndarray
    frame_id: str


@dataclass(frozen=True)
class ChecksRecord:
    """The live figures and checks of a flight at ``t_s`` (``/checks``, JSON)."""

    t_s: float
    doc: dict


@dataclass(frozen=True)
class UnknownRecord:
    """A message whose type the reader does not know (kept raw, counted in the warnings)."""

    topic: str
    t_s: float
    msgtype: str
    data: bytes


Record = (ImuRecord | PointsRecord | AdcRecord | FlowRecord | RangeRecord | OdometryRecord
          | ImageRecord | SarWindowRecord | OccupancyGridRecord | PathRecord | ChecksRecord | UnknownRecord)
