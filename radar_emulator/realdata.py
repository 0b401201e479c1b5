"""Readers for the real TI mmWave recordings in ``../shared/realdata`` (see its README).

- OpenRadar raw ADC captures (``openradar_adc/*.npy``): float / complex arrays whose parts hold
  16-bit ADC words, and :func:`openradar_radar_config`, the chirp profile given with them.
- The ti_mmwave_rospkg ROS 1 bag (``ti_mmwave_rospkg_demo/``): radar point clouds
  (sensor_msgs/PointCloud2), IMU (sensor_msgs/Imu) and the radar-to-body calibration YAML.

Time base of the bag: the radar scans carry zero header stamps and the IMU header stamps run on a
different clock (about 338525 s behind the bag's record times), so :func:`read_ti_mmwave_bag`
stamps every message with its bag record time by default (:class:`BagTime`), relative to the bag
start: one clock for radar and IMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from uavsar.radar_config import AntennaArray, ChirpConfig, FrameConfig, RadarConfig


class RealDataError(ValueError):
    """A recording that is missing, truncated or not in the expected layout."""


# --------------------------------------------------------------------------------------------
# OpenRadar ADC captures
# --------------------------------------------------------------------------------------------
def _to_int16(values: np.ndarray, what: str) -> np.ndarray:
    """Float array holding 16-bit words (as int16 -32768..32767 or as uint16 0..65535) -> int16."""
    v = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(v)):
        raise RealDataError(f"{what}: non-finite values")
    if np.any(v != np.round(v)) or v.min(initial=0) < -32768 or v.max(initial=0) > 65535:
        raise RealDataError(f"{what}: values are not 16-bit integers (range {v.min()}..{v.max()})")
    return (v.astype(np.int64) & 0xFFFF).astype(np.uint16).view(np.int16)


def load_openradar_adc(path: str | Path, expected_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Load an OpenRadar ``.npy`` (or ``chirp.txt``) capture as int16-exact samples.

    The files store 16-bit ADC words as float (real and imaginary part separately for complex
    captures; two's-complement words appear as 0..65535). Each part is cast to int16, then the
    result is ``complex64`` (I + jQ) when the file is complex, else ``int16`` real samples.

    Parameters
    ----------
    path : ``.npy`` file, or a text file of one complex value per line (``chirp.txt``).
    expected_shape : when given, the array must have this shape (e.g. (128, 8, 128) =
        (chirp loops C, virtual channels V, samples S) for ``doppler_example_1.npy``).

    Raises
    ------
    RealDataError
        Missing file, non-16-bit values, or a shape other than ``expected_shape``.
    """
    path = Path(path)
    if not path.is_file():
        raise RealDataError(f"no such capture: {path}")
    raw = np.load(path, allow_pickle=False) if path.suffix == ".npy" else np.loadtxt(path, dtype=complex)
    if expected_shape is not None and tuple(raw.shape) != tuple(expected_shape):
        raise RealDataError(f"{path.name}: shape {raw.shape}, expected {tuple(expected_shape)}")
    if np.iscomplexobj(raw):
        i = _to_int16(raw.real, f"{path.name} (I)")
        q = _to_int16(raw.imag, f"{path.name} (Q)")
        return (i.astype(np.float32) + 1j * q.astype(np.float32)).astype(np.complex64)
    return _to_int16(raw, path.name)


def openradar_radar_config() -> RadarConfig:
    """The chirp profile given with the OpenRadar captures (77 GHz AWR/IWR 1xxx, 2 TX x 4 RX TDM).

    Start 77.4201 GHz, slope 60 MHz/us, 2500 ksps complex, 128 samples (T_s = 51.2 us), idle 30 us,
    ramp end 62 us, 128 loops. The ADC window must fit the ramp: ADC start 6 us (+ 51.2 us = 57.2 us
    <= 62 us; anything above 10.8 us would not fit). Not documented, hence assumed: ADC start 6 us,
    frame period 100 ms, and the array: TX1/TX3 2 lambda apart and 4 RX at lambda/2 along y (an
    8-element uniform virtual array, as on the xWR1443/1843 boosters).
    Derived: range bin c / (2 S T_s) = 4.88 cm, d_max 6.25 m, v_max = lambda / (4 * 2 * 92 us)
    = 5.1 m/s.
    """
    chirp = ChirpConfig(
        start_freq_hz=77.4201e9,
        slope_hz_per_s=60e12,
        n_samples=128,
        sample_rate_hz=2.5e6,
        idle_time_s=30e-6,
        ramp_end_time_s=62e-6,
        adc_start_time_s=6e-6,
    )
    lam = chirp.wavelength_m
    rx = np.zeros((4, 3))
    rx[:, 1] = np.arange(4) * lam / 2
    tx = np.zeros((2, 3))
    tx[1, 1] = 2 * lam
    return RadarConfig("OpenRadar-1xxx", chirp, FrameConfig(n_loops=128, frame_period_s=0.1), AntennaArray(tx, rx))


# --------------------------------------------------------------------------------------------
# ROS 1 bag of ti_mmwave_rospkg
# --------------------------------------------------------------------------------------------
_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""sensor_msgs/PointField datatype codes (INT8 .. FLOAT64) -> numpy type codes."""


def pointcloud2_dtype(fields, point_step: int, is_bigendian: bool) -> np.dtype:
    """Structured numpy dtype of one PointCloud2 point from the message's own field list.

    ``fields``: sequence of objects with ``name``, ``offset``, ``datatype``, ``count`` (as in
    sensor_msgs/PointField); padding between fields and up to ``point_step`` is kept as gaps.
    """
    order = ">" if is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if f.datatype not in _POINTFIELD_DTYPES:
            raise RealDataError(f"PointField {f.name!r}: unknown datatype {f.datatype}")
        base = np.dtype(order + _POINTFIELD_DTYPES[f.datatype])
        names.append(f.name)
        formats.append(base if f.count <= 1 else (base, (int(f.count),)))
        offsets.append(int(f.offset))
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})
    return dt


def decode_pointcloud2(msg) -> np.ndarray:
    """All points of a sensor_msgs/PointCloud2 as a structured array (height * width,).

    Reads the layout from the message (fields, offsets, datatypes, ``is_bigendian``,
    ``point_step``, ``row_step`` padding); fields come back in native byte order.
    """
    dt = pointcloud2_dtype(msg.fields, msg.point_step, bool(msg.is_bigendian))
    data = np.asarray(msg.data, dtype=np.uint8)
    h, w = int(msg.height), int(msg.width)
    if h * w == 0:
        return np.zeros(0, dtype=dt.newbyteorder("="))
    if msg.row_step < w * msg.point_step or data.size < h * msg.row_step:
        raise RealDataError(
            f"PointCloud2 data has {data.size} bytes; {h} rows x row_step {msg.row_step} "
            f"(>= {w} x point_step {msg.point_step}) expected"
        )
    rows = data[: h * msg.row_step].reshape(h, msg.row_step)[:, : w * msg.point_step]
    pts = np.ascontiguousarray(rows).view(dt).reshape(-1)
    return pts.astype(dt.newbyteorder("="))


class BagTime(str, Enum):
    """Which clock stamps the messages: bag record time, or the message header stamps."""

    RECORD = "record"
    HEADER = "header"


@dataclass(frozen=True)
class ImuLog:
    """IMU samples: ``t_s`` (K,), ``gyro_rad_s`` (K, 3), ``accel_m_s2`` (K, 3) in the IMU's own
    frame (the message's ``frame_id``), ``orientation_xyzw`` (K, 4; scalar last, all zeros when
    the driver gives none); ``stamp_s`` (K,): each sample's header stamp, absolute seconds on the
    sensor's own clock (0 where the driver sets none), whatever ``t_s`` was taken from."""

    t_s: np.ndarray
    gyro_rad_s: np.ndarray
    accel_m_s2: np.ndarray
    orientation_xyzw: np.ndarray
    frame_id: str
    stamp_s: np.ndarray | None = None


@dataclass(frozen=True)
class BaroLog:
    """Barometer samples (sensor_msgs/FluidPressure) of ``topic``: ``t_s`` (K,) on the log's clock,
    ``stamp_s`` (K,) header stamps (absolute, the sensor's clock), ``pressure_Pa`` (K,),
    ``variance_Pa2`` (K,; 0 = unknown, REP 145)."""

    topic: str
    t_s: np.ndarray
    stamp_s: np.ndarray
    pressure_Pa: np.ndarray
    variance_Pa2: np.ndarray


@dataclass(frozen=True)
class RadarScan:
    """One radar scan: ``t_s`` and ``points_N5`` = [x, y, z, velocity, intensity] (radar frame of
    the driver: x forward, y left, z up; velocity is the driver's radial velocity [m/s])."""

    t_s: float
    points_N5: np.ndarray


@dataclass(frozen=True)
class FieldLog:
    """A recorded flight or hand-held run: radar scans, IMU, and the clock they share.

    ``t0_s`` is the absolute time (s since the Unix epoch, on the chosen clock) that ``t_s = 0``
    stands for; ``trigger_t_s`` the radar hardware-trigger times when the bag has them, and
    ``trigger_stamp_s`` their header stamps (absolute, the sensor clock); ``baro`` the barometer
    when one was asked for or found (``baro_note`` says which and how).
    """

    scans: tuple[RadarScan, ...]
    imu: ImuLog
    t0_s: float
    time_source: BagTime
    trigger_t_s: np.ndarray
    trigger_stamp_s: np.ndarray | None = None
    baro: BaroLog | None = None
    baro_note: str = ""

    @property
    def n_scans(self) -> int:
        return len(self.scans)


def _stamp_s(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def read_ti_mmwave_bag(
    path: str | Path,
    radar_topic: str = "/ti_mmwave/radar_scan_pcl",
    imu_topic: str = "/sensor_platform/imu",
    trigger_topic: str | None = "/sensor_platform/radar_right/trigger",
    time_source: BagTime = BagTime.RECORD,
    baro_topic: str | None = None,
    find_baro: bool = False,
) -> FieldLog:
    """Read radar point clouds and IMU from a ti_mmwave_rospkg ROS 1 (or ROS 2) bag.

    Parameters
    ----------
    path : bag file (``rosbags.highlevel.AnyReader``).
    radar_topic : sensor_msgs/PointCloud2 topic with fields x, y, z, intensity, velocity.
    imu_topic : sensor_msgs/Imu topic.
    trigger_topic : std_msgs/Header trigger topic, or None (skipped when absent from the bag).
    time_source : RECORD (bag record time; default, because this driver leaves the scan header
        stamps at zero) or HEADER (message header stamps).
    baro_topic : sensor_msgs/FluidPressure topic to read as the barometer (must be in the bag), or
        None: with ``find_baro`` the bag's one FluidPressure topic when it has exactly one, else none.

    Raises
    ------
    RealDataError
        Missing file or topic, a topic of the wrong type, or a point cloud without the five fields.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise RealDataError(f"no such bag: {path}")
    time_source = BagTime(time_source)
    try:
        return _read_ti_mmwave_bag(AnyReader, path, radar_topic, imu_topic, trigger_topic, time_source, baro_topic,
                                   find_baro)
    except RealDataError:
        raise
    except Exception as e:  # noqa: BLE001 - rosbags' errors (empty, truncated, not a bag) share no public base
        size = f"{path.stat().st_size} bytes" if path.is_file() else "folder"
        raise RealDataError(f"{path.name}: cannot read bag ({size}): {type(e).__name__}: {e}") from None


FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"


def _baro_topic(path: Path, connections, baro_topic: str | None, find_baro: bool) -> tuple[str | None, str]:
    """The barometer topic to read and a sentence saying how it was chosen."""
    types: dict[str, set] = {}
    for c in connections:
        types.setdefault(c.topic, set()).add(c.msgtype)
    if baro_topic is not None:
        if baro_topic not in types:
            raise RealDataError(f"{path.name}: no topic {baro_topic!r}; topics: {sorted(types)}")
        if types[baro_topic] != {FLUID_PRESSURE}:
            raise RealDataError(f"{path.name}: topic {baro_topic!r} is {', '.join(sorted(types[baro_topic]))}, "
                                f"expected {FLUID_PRESSURE}")
        return baro_topic, f"{baro_topic} (named in the field map)"
    if not find_baro:
        return None, "no barometer asked for"
    found = sorted(t for t, ty in types.items() if ty == {FLUID_PRESSURE})
    if len(found) == 1:
        return found[0], f"{found[0]} (the bag's only {FLUID_PRESSURE} topic)"
    if not found:
        return None, f"none: the bag has no {FLUID_PRESSURE} topic"
    return None, f"none: the bag has {len(found)} {FLUID_PRESSURE} topics ({', '.join(found)}); name one as topic_baro"


def _read_ti_mmwave_bag(AnyReader, path: Path, radar_topic: str, imu_topic: str, trigger_topic: str | None,
                        time_source: BagTime, baro_topic: str | None = None, find_baro: bool = False) -> FieldLog:
    radar_raw: list[tuple[float, np.ndarray]] = []
    imu_rows: list[tuple] = []
    trig: list[tuple[float, float]] = []
    baro_rows: list[tuple[float, float, float, float]] = []
    frame_id = ""
    with AnyReader([path]) as reader:
        topics = {c.topic for c in reader.connections}
        for t in (radar_topic, imu_topic):
            if t not in topics:
                raise RealDataError(f"{path.name}: no topic {t!r}; topics: {sorted(topics)}")
        for t, want in ((radar_topic, "sensor_msgs/msg/PointCloud2"), (imu_topic, "sensor_msgs/msg/Imu")):
            got = sorted({c.msgtype for c in reader.connections if c.topic == t})
            if got != [want]:
                raise RealDataError(f"{path.name}: topic {t!r} is {', '.join(got)}, expected {want}")
        baro_topic, baro_note = _baro_topic(path, reader.connections, baro_topic, find_baro)
        wanted = [c for c in reader.connections if c.topic in {radar_topic, imu_topic, trigger_topic, baro_topic}]
        for conn, t_ns, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            header = msg if conn.topic == trigger_topic else msg.header
            stamp = _stamp_s(header)
            t = t_ns * 1e-9 if time_source is BagTime.RECORD else stamp
            if conn.topic == radar_topic:
                pts = decode_pointcloud2(msg)
                missing = {"x", "y", "z", "velocity", "intensity"} - set(pts.dtype.names or ())
                if missing:
                    raise RealDataError(f"{radar_topic}: point cloud lacks fields {sorted(missing)}")
                arr = np.column_stack([pts[k].astype(np.float64) for k in ("x", "y", "z", "velocity", "intensity")])
                radar_raw.append((t, arr.reshape(-1, 5)))
            elif conn.topic == imu_topic:
                frame_id = header.frame_id
                g, a, q = msg.angular_velocity, msg.linear_acceleration, msg.orientation
                imu_rows.append((t, g.x, g.y, g.z, a.x, a.y, a.z, q.x, q.y, q.z, q.w, stamp))
            elif conn.topic == baro_topic:
                baro_rows.append((t, stamp, float(msg.fluid_pressure), float(msg.variance)))
            else:
                trig.append((t, stamp))
    imu = np.asarray(imu_rows, dtype=np.float64).reshape(-1, 12)
    firsts = [x for x in (radar_raw[0][0] if radar_raw else None, imu[0, 0] if len(imu) else None) if x is not None]
    t0 = min(firsts) if firsts else 0.0
    imu = imu[np.argsort(imu[:, 0], kind="stable")]
    scans = tuple(RadarScan(t_s=t - t0, points_N5=p) for t, p in sorted(radar_raw, key=lambda s: s[0]))
    log = ImuLog(
        t_s=imu[:, 0] - t0,
        gyro_rad_s=imu[:, 1:4],
        accel_m_s2=imu[:, 4:7],
        orientation_xyzw=imu[:, 7:11],
        frame_id=frame_id,
        stamp_s=imu[:, 11],
    )
    tr = np.asarray(trig, dtype=np.float64).reshape(-1, 2)
    tr = tr[np.argsort(tr[:, 0], kind="stable")]
    baro = None
    if baro_topic is not None:
        b = np.asarray(baro_rows, dtype=np.float64).reshape(-1, 4)
        b = b[np.argsort(b[:, 0], kind="stable")]
        baro = BaroLog(topic=baro_topic, t_s=b[:, 0] - t0, stamp_s=b[:, 1], pressure_Pa=b[:, 2], variance_Pa2=b[:, 3])
        baro_note += f": {b.shape[0]} samples"
    return FieldLog(scans=scans, imu=log, t0_s=t0, time_source=time_source, trigger_t_s=tr[:, 0] - t0,
                    trigger_stamp_s=tr[:, 1], baro=baro, baro_note=baro_note)


@dataclass(frozen=True)
class RadarCalibration:
    """Radar-to-body extrinsics of the ti_mmwave_rospkg rig.

    ``p_BR_B`` (3,): radar origin in body coordinates [m] (``l_b_r_*``); ``q_BR_xyzw`` (4,): the
    rotation radar -> body, scalar last (``q_b_r_*``, normalised); ``R_BR`` (3, 3) rotates radar
    vectors into body axes; ``radar_frame_s``: exposure time of one scan; ``topics``: the topic
    names the YAML lists.
    """

    p_BR_B: np.ndarray
    q_BR_xyzw: np.ndarray
    radar_frame_s: float
    radar_rate_hz: float
    topics: dict

    @property
    def R_BR(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(self.q_BR_xyzw).as_matrix()


def read_calibration(path: str | Path) -> RadarCalibration:
    """Read ``calib_ti_mmwave_rospkg.yaml`` (l_b_r_*, q_b_r_*, radar_frame_ms, radar_rate, topic_*).

    Raises RealDataError naming the file and the key: missing, unreadable or not a YAML mapping,
    an extrinsic missing or not a finite number, a quaternion not of unit norm.
    """
    doc = read_yaml_mapping(path, "calibration file")
    name = path.name
    p = np.array([_finite(doc, f"l_b_r_{a}", name) for a in "xyz"])
    q = np.array([_finite(doc, f"q_b_r_{a}", name) for a in "xyzw"])
    with np.errstate(over="ignore", invalid="ignore"):  # 1e308-sized entries: an inf norm, refused below
        n = float(np.linalg.norm(q))
    if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
        raise RealDataError(f"{name}: q_b_r has norm {n}, not a unit quaternion")
    frame_ms = _finite(doc, "radar_frame_ms", name, positive=True) if "radar_frame_ms" in doc else float("nan")
    rate = _finite(doc, "radar_rate", name, positive=True) if "radar_rate" in doc else float("nan")
    topics = {k: v for k, v in doc.items() if isinstance(k, str) and k.startswith("topic_")}
    for k, v in topics.items():
        if v is not None and not isinstance(v, str):
            raise RealDataError(f"{name}: {k}: expected a topic name (string), got {type(v).__name__}")
    return RadarCalibration(p_BR_B=p, q_BR_xyzw=q / n, radar_frame_s=frame_ms * 1e-3, radar_rate_hz=rate, topics=topics)


MAX_YAML_BYTES = 1 * 2**20
"""Largest calibration / field-map YAML read [bytes] (1 MiB); ``calib_ti_mmwave_rospkg.yaml`` is 576 bytes."""


def read_yaml_mapping(path: str | Path, what: str) -> dict:
    """A small YAML file's top-level mapping; RealDataError (naming the file) for anything else.

    Refuses a missing or unreadable file, one over `MAX_YAML_BYTES`, text that is not UTF-8 or
    not YAML, and a document that is not a mapping with string keys.
    """
    from radar_emulator.yamlfile import load_yaml_file

    path = Path(path)
    if not path.is_file():
        raise RealDataError(f"no such {what}: {path}")
    doc = load_yaml_file(path, MAX_YAML_BYTES, RealDataError, path.name, "MAX_YAML_BYTES")
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise RealDataError(f"{path.name}: the top level must be a mapping of keys, got {type(doc).__name__}")
    bad = [k for k in doc if not isinstance(k, str)]
    if bad:
        raise RealDataError(f"{path.name}: keys must be strings, got {str(bad[0])[:40]!r}")
    return doc


def _finite(doc: dict, key: str, name: str, *, positive: bool = False) -> float:
    """``doc[key]`` as a finite float (``> 0`` if ``positive``); RealDataError naming the key."""
    if key not in doc:
        raise RealDataError(f"{name}: missing extrinsic {key!r}")
    v = doc[key]
    ok = isinstance(v, (int, float)) and not isinstance(v, bool)
    try:
        ok = ok and math.isfinite(v) and (v > 0 or not positive)
    except OverflowError:
        ok = False
    if not ok:
        shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
        raise RealDataError(f"{name}: {key}: expected a finite{' positive' if positive else ''} number, got {shown}")
    return float(v)
