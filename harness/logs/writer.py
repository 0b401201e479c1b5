"""FlightLogWriter: a chunked MCAP file of ROS 2 messages that survives a killed run.

Layout: MCAP profile ``ros2``, schemas ``ros2msg`` (the message definitions with dependencies),
messages CDR (``rosbags`` serialisation), one channel per topic (:mod:`harness.logs.schema`).
``log_time`` and the header stamps are simulation time in ns; ``publish_time`` is wall-clock ns.

Crash tolerance: messages are collected into an MCAP chunk which is compressed, written and
flushed to the operating system when it covers ``flush_period_s`` of simulation time or holds
``chunk_bytes`` bytes. A process killed with SIGKILL therefore loses at most the chunk in progress;
everything before it is a readable prefix (no summary section: :class:`FlightLogReader` reads it
sequentially and warns; Foxglove and the ``mcap`` CLI (``mcap recover``) read it too).
:meth:`close` writes the summary and footer, making a normal indexed file.
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from types import TracebackType

import numpy as np

from harness.logs.schema import (
    POINT_FIELDS,
    TOPIC_TYPES,
    LogError,
    MsgType,
    Topic,
    msgdef,
    typestore,
)
from uavsar.measurements import FlowMeasurement, RangeMeasurement

__all__ = ["FlightLogWriter"]

FRAME_BODY = "base_link_frd"
FRAME_NED = "map_ned"
FRAME_WORLD = "world_enu"
"""The scene's world frame (x east, y north, z up; `harness.world.frames`): the pass maps' frame."""


def _ns(t_s: float) -> int:
    if not (isinstance(t_s, (int, float, np.floating)) and math.isfinite(t_s) and t_s >= 0):
        raise LogError(f"log time must be a finite simulation time >= 0 s, got {t_s!r}")
    return int(round(float(t_s) * 1e9))


def _vec3(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (3,):
        raise LogError(f"{name} must have shape (3,), got {a.shape}")
    return a


def _quat(q, name: str) -> np.ndarray:
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (4,) or not np.all(np.isfinite(a)) or abs(np.linalg.norm(a) - 1.0) > 1e-3:
        raise LogError(f"{name} must be a unit quaternion (x, y, z, w), shape (4,), got {a!r}")
    return a / np.linalg.norm(a)


def _rot_xyzw(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


class FlightLogWriter:
    """Write a flight log (one ``.mcap`` file) with typed methods; a context manager.

    Parameters
    ----------
    path : the ``.mcap`` file to create (parent folders are made).
    flush_period_s : close, write and flush the chunk in progress once it spans this much
        simulation time [s] (what a SIGKILL can lose at most).
    chunk_bytes : ... or once it holds this many bytes of serialised messages.
    metadata : strings stored in an MCAP metadata record ``uavsar`` (scenario, seed, backend).
    mirror : also hands every message to ``mirror.publish(topic, msgtype, t_ns, data)`` (the same
        CDR bytes, schema and channel as the file: the live view, :mod:`harness.logs.live`).

    The write methods may be called from several threads (the physics loop, the live synthetic
    array): one lock serialises them.

    Raises
    ------
    LogError
        A bad argument to a write method (shape, non-finite time, unknown topic).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        flush_period_s: float = 0.5,
        chunk_bytes: int = 4 * 1024 * 1024,
        metadata: dict[str, str] | None = None,
        mirror=None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if not (flush_period_s > 0 and chunk_bytes > 0):
            raise LogError("flush_period_s and chunk_bytes must be > 0")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_period_s = float(flush_period_s)
        self.chunk_bytes = int(chunk_bytes)
        self._file = open(self.path, "wb")
        self._mcap = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.LZ4)
        self._mcap.start(profile="ros2", library="uavsar harness.logs")
        if metadata:
            self._mcap.add_metadata("uavsar", {str(k): str(v) for k, v in metadata.items()})
        self._store = typestore()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._chunk_t0_ns: int | None = None
        self._chunk_n_bytes = 0
        self._closed = False
        self._lock = threading.RLock()
        self.mirror = mirror
        self.n_messages = 0
        self.n_messages_flushed = 0
        """Messages in chunks already written and flushed (what a SIGKILL now would leave)."""

    # ------------------------------------------------------------------ plumbing
    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def _channel(self, topic: str, msgtype: MsgType) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if msgtype.value not in self._schemas:
            self._schemas[msgtype.value] = self._mcap.register_schema(
                name=msgtype.value, encoding="ros2msg", data=msgdef(msgtype).encode()
            )
        cid = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype.value],
            metadata={"offered_qos_profiles": ""},
        )
        self._channels[topic] = cid
        self._seq[topic] = 0
        return cid

    def _write(self, topic: str | Topic, msgtype: MsgType, t_ns: int, msg) -> None:
        with self._lock:
            self._write_locked(topic, msgtype, t_ns, msg)

    def _write_locked(self, topic: str | Topic, msgtype: MsgType, t_ns: int, msg) -> None:
        if self._closed:
            raise LogError(f"{self.path.name}: write after close")
        topic = getattr(topic, "value", topic)
        expected = TOPIC_TYPES.get(Topic(topic)) if topic in {t.value for t in Topic} else None
        if expected is not None and expected is not msgtype:
            raise LogError(f"topic {topic} carries {expected.value}, not {msgtype.value}")
        cid = self._channel(topic, msgtype)
        data = bytes(self._store.serialize_cdr(msg, msgtype.value))
        self._mcap.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=time.time_ns(),
                               sequence=self._seq[topic])
        self._seq[topic] += 1
        self.n_messages += 1
        self._chunk_n_bytes += len(data)
        if self.mirror is not None:
            self.mirror.publish(topic, msgtype.value, t_ns, data)
        if self._chunk_t0_ns is None:
            self._chunk_t0_ns = t_ns
        if abs(t_ns - self._chunk_t0_ns) >= self.flush_period_s * 1e9 or self._chunk_n_bytes >= self.chunk_bytes:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress, write it and flush the file to the operating system."""
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        if self._closed:
            return
        self._mcap.flush()
        self._file.flush()
        self._chunk_t0_ns = None
        self._chunk_n_bytes = 0
        self.n_messages_flushed = self.n_messages

    def close(self) -> None:
        """Write the last chunk, the summary (index, statistics) and the footer; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._mcap.finish()
            self._file.close()
            self._closed = True

    # ------------------------------------------------------------------ message builders
    def _header(self, t_ns: int, frame_id: str):
        ts = self._store.types
        return ts["std_msgs/msg/Header"](
            stamp=ts["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000),
            frame_id=frame_id,
        )

    def _v3(self, v):
        return self._store.types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _q(self, q):
        return self._store.types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    # ------------------------------------------------------------------ typed writes
    def write_imu(self, t_s: float, accel: np.ndarray, gyro: np.ndarray, q: np.ndarray | None = None,
                  *, topic: str | Topic = Topic.IMU, frame_id: str = FRAME_BODY) -> None:
        """sensor_msgs/Imu: specific force ``accel`` [m/s^2] and rates ``gyro`` [rad/s], body FRD;
        ``q`` the attitude body -> NED (x, y, z, w) or None (orientation covariance[0] = -1, as
        REP 145 marks "no orientation")."""
        t_ns = _ns(t_s)
        a, g = _vec3(accel, "accel"), _vec3(gyro, "gyro")
        cov = np.zeros(9)
        if q is None:
            qq = np.array([0.0, 0.0, 0.0, 1.0])
            cov[0] = -1.0
        else:
            qq = _quat(q, "q")
        msg = self._store.types[MsgType.IMU.value](
            header=self._header(t_ns, frame_id), orientation=self._q(qq), orientation_covariance=cov,
            angular_velocity=self._v3(g), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self._v3(a), linear_acceleration_covariance=np.zeros(9),
        )
        self._write(topic, MsgType.IMU, t_ns, msg)

    def _pointcloud(self, t_ns: int, points_N5: np.ndarray, frame_id: str):
        pts = np.asarray(points_N5)
        if pts.ndim != 2 or pts.shape[1] != 5:
            raise LogError(f"points must have shape (N, 5) [x, y, z, velocity, snr], got {pts.shape}")
        ts = self._store.types
        PF = ts["sensor_msgs/msg/PointField"]
        fields = [PF(name=n, offset=4 * i, datatype=PF.FLOAT32, count=1) for i, n in enumerate(POINT_FIELDS)]
        data = np.ascontiguousarray(pts, dtype="<f4").view(np.uint8).reshape(-1)
        return ts[MsgType.POINTCLOUD2.value](
            header=self._header(t_ns, frame_id), height=1, width=pts.shape[0], fields=fields,
            is_bigendian=False, point_step=20, row_step=20 * pts.shape[0], data=data, is_dense=True,
        )

    def write_points(self, topic: str | Topic, t_s: float, points_N5: np.ndarray, *, frame_id: str | None = None) -> None:
        """sensor_msgs/PointCloud2 with float32 fields x, y, z, velocity, snr (radar frame)."""
        t_ns = _ns(t_s)
        name = getattr(topic, "value", topic)
        frame = frame_id or name.strip("/").replace("/points", "").replace("/", "_")
        self._write(topic, MsgType.POINTCLOUD2, t_ns, self._pointcloud(t_ns, points_N5, frame))

    def write_adc(self, topic: str | Topic, t_s: float, radar_name: str, adc_CVS: np.ndarray,
                  chirp=None, *, n_tx: int = 0, n_rx: int = 0, frame_period_s: float = float("nan")) -> None:
        """uavsar_msgs/RadarCube: ``adc_CVS`` (C, V, S) complex (or int16 real) as int16 I/Q.

        ``chirp`` is a :class:`uavsar.radar_config.ChirpConfig` (or a :class:`RadarConfig`, whose
        chirp, array and frame period are used), or None (profile fields NaN).
        Raises LogError if the samples do not fit int16 exactly (the ADC words are 16-bit).
        """
        t_ns = _ns(t_s)
        adc = np.asarray(adc_CVS)
        if adc.ndim != 3:
            raise LogError(f"adc_CVS must have shape (C, V, S), got {adc.shape}")
        iq = np.stack([adc.real, adc.imag if np.iscomplexobj(adc) else np.zeros(adc.shape)], axis=-1)
        if not np.all(np.isfinite(iq)) or np.any(iq != np.round(iq)) or iq.min(initial=0) < -32768 or iq.max(initial=0) > 32767:
            raise LogError("adc_CVS: I and Q must be int16 ADC words (integers in -32768..32767)")
        cfg = getattr(chirp, "chirp", chirp)
        if chirp is not None and hasattr(chirp, "frame"):  # a RadarConfig
            frame_period_s = float(chirp.frame.frame_period_s)
            n_tx, n_rx = n_tx or int(chirp.array.n_tx), n_rx or int(chirp.array.n_rx)
        nan = float("nan")
        g = (lambda k: float(getattr(cfg, k))) if cfg is not None else (lambda k: nan)
        msg = self._store.types[MsgType.RADAR_CUBE.value](
            header=self._header(t_ns, radar_name), radar_name=radar_name,
            n_chirps=adc.shape[0], n_channels=adc.shape[1], n_samples=adc.shape[2], n_tx=int(n_tx), n_rx=int(n_rx),
            start_freq_hz=g("start_freq_hz"), slope_hz_per_s=g("slope_hz_per_s"), sample_rate_hz=g("sample_rate_hz"),
            idle_time_s=g("idle_time_s"), ramp_end_time_s=g("ramp_end_time_s"), adc_start_time_s=g("adc_start_time_s"),
            frame_period_s=float(frame_period_s), data=iq.astype(np.int16).reshape(-1),
        )
        self._write(topic, MsgType.RADAR_CUBE, t_ns, msg)

    def write_flow(self, t_s: float, flow: FlowMeasurement, *, topic: str | Topic = Topic.FLOW) -> None:
        """uavsar_msgs/OpticalFlow from a :class:`FlowMeasurement` (lossless)."""
        t_ns = _ns(t_s)
        msg = self._store.types[MsgType.OPTICAL_FLOW.value](
            header=self._header(t_ns, FRAME_BODY), integration_time_s=float(flow.integration_time_s),
            integrated_x_rad=float(flow.integrated_x_rad), integrated_y_rad=float(flow.integrated_y_rad),
            integrated_xgyro_rad=float(flow.integrated_xgyro_rad), integrated_ygyro_rad=float(flow.integrated_ygyro_rad),
            integrated_zgyro_rad=float(flow.integrated_zgyro_rad), quality=int(np.clip(flow.quality, 0, 255)),
            distance_m=float(flow.distance_m), valid=bool(flow.valid), reason=str(flow.reason),
            velocity_body=self._v3(flow.v_B_m_s),
        )
        self._write(topic, MsgType.OPTICAL_FLOW, t_ns, msg)

    def write_range(self, t_s: float, rng: RangeMeasurement, *, topic: str | Topic = Topic.RANGE,
                    field_of_view_rad: float = 0.1) -> None:
        """sensor_msgs/Range (radiation_type INFRARED=1 is the nearest; ``range`` = NaN when invalid,
        REP 117). Quality and covariance do not fit the message: the reader restores quality as
        100 for a valid range, 0 otherwise."""
        t_ns = _ns(t_s)
        Range = self._store.types[MsgType.RANGE.value]
        msg = Range(
            header=self._header(t_ns, "radar_down"), radiation_type=1, field_of_view=float(field_of_view_rad),
            min_range=float(rng.min_distance_m), max_range=float(rng.max_distance_m),
            range=float(rng.distance_m) if rng.valid else float("nan"),
        )
        self._write(topic, MsgType.RANGE, t_ns, msg)

    def write_odometry(self, topic: str | Topic, t_s: float, p_N: np.ndarray, v_N: np.ndarray,
                       q_NB_xyzw: np.ndarray, frame: str = FRAME_NED, *, child_frame: str = FRAME_BODY) -> None:
        """nav_msgs/Odometry: pose ``p_N`` [m], ``q_NB`` (x, y, z, w) in ``frame``; the twist is in
        the child (body FRD) frame as ROS defines it: ``v_B = R_NB^T v_N`` (the reader turns it back)."""
        t_ns = _ns(t_s)
        p, v, q = _vec3(p_N, "p_N"), _vec3(v_N, "v_N"), _quat(q_NB_xyzw, "q_NB_xyzw")
        v_B = _rot_xyzw(q).T @ v
        ts = self._store.types
        pose = ts["geometry_msgs/msg/PoseWithCovariance"](
            pose=ts["geometry_msgs/msg/Pose"](position=ts["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                              orientation=self._q(q)),
            covariance=np.zeros(36),
        )
        twist = ts["geometry_msgs/msg/TwistWithCovariance"](
            twist=ts["geometry_msgs/msg/Twist"](linear=self._v3(v_B), angular=self._v3(np.zeros(3))),
            covariance=np.zeros(36),
        )
        msg = ts[MsgType.ODOMETRY.value](header=self._header(t_ns, frame), child_frame_id=child_frame, pose=pose, twist=twist)
        self._write(topic, MsgType.ODOMETRY, t_ns, msg)

    def write_image(self, t_s: float, img: np.ndarray, *, topic: str | Topic = Topic.SAR_IMAGE,
                    frame_id: str = "radar_front") -> None:
        """sensor_msgs/Image, encoding 32FC1, little endian: e.g. ``img_RA`` (range rows, angle cols)."""
        t_ns = _ns(t_s)
        a = np.asarray(img)
        if a.ndim != 2:
            raise LogError(f"image must be 2-D (rows, cols), got {a.shape}")
        a = np.ascontiguousarray(np.abs(a) if np.iscomplexobj(a) else a, dtype="<f4")
        msg = self._store.types[MsgType.IMAGE.value](
            header=self._header(t_ns, frame_id), height=a.shape[0], width=a.shape[1], encoding="32FC1",
            is_bigendian=0, step=4 * a.shape[1], data=a.view(np.uint8).reshape(-1),
        )
        self._write(topic, MsgType.IMAGE, t_ns, msg)

    def write_sar_points(self, t_s: float, points_N5: np.ndarray, *, frame_id: str = "radar_front") -> None:
        """The synthetic array's predicted point cloud on /sar/points (same fields as radar points)."""
        self.write_points(Topic.SAR_POINTS, t_s, points_N5, frame_id=frame_id)

    def write_sar_window(self, t_s: float, accepted: bool, reason: str = "", *, t_start_s: float = float("nan"),
                         t_end_s: float = float("nan"), n_frames: int = 0) -> None:
        """uavsar_msgs/SarWindow: the motion gate's decision on one window."""
        t_ns = _ns(t_s)
        msg = self._store.types[MsgType.SAR_WINDOW.value](
            header=self._header(t_ns, "radar_front"), accepted=bool(accepted), reason=str(reason),
            t_start_s=float(t_start_s), t_end_s=float(t_end_s), n_frames=int(n_frames),
        )
        self._write(Topic.SAR_WINDOW, MsgType.SAR_WINDOW, t_ns, msg)

    def write_occupancy_grid(self, topic: str | Topic, t_s: float, occupancy_YX: np.ndarray, resolution_m: float,
                             origin_xy_m, *, frame_id: str = FRAME_WORLD) -> None:
        """nav_msgs/OccupancyGrid: ``occupancy_YX`` (height rows along y, width columns along x) int8,
        0..100 percent or -1 unknown; cell (0, 0)'s corner at ``origin_xy_m`` in ``frame_id`` (no
        rotation). ``info.map_load_time`` is the stamp (simulation time)."""
        t_ns = _ns(t_s)
        occ = np.asarray(occupancy_YX)
        if occ.ndim != 2 or occ.size == 0:
            raise LogError(f"occupancy grid must be 2-D (rows y, cols x), got {occ.shape}")
        if not np.issubdtype(occ.dtype, np.integer) or occ.min() < -1 or occ.max() > 100:
            raise LogError("occupancy values must be integers in -1 (unknown) .. 100")
        o = np.asarray(origin_xy_m, float).reshape(-1)
        if o.shape != (2,) or not np.all(np.isfinite(o)) or not (math.isfinite(resolution_m) and resolution_m > 0):
            raise LogError(f"occupancy grid origin must be (x, y) finite and resolution > 0, got {origin_xy_m!r}, {resolution_m!r}")
        ts = self._store.types
        stamp = self._header(t_ns, frame_id)
        info = ts["nav_msgs/msg/MapMetaData"](
            map_load_time=stamp.stamp, resolution=float(resolution_m), width=int(occ.shape[1]), height=int(occ.shape[0]),
            origin=ts["geometry_msgs/msg/Pose"](position=ts["geometry_msgs/msg/Point"](x=float(o[0]), y=float(o[1]), z=0.0),
                                                orientation=self._q(np.array([0.0, 0.0, 0.0, 1.0]))),
        )
        msg = ts[MsgType.OCCUPANCY_GRID.value](header=stamp, info=info,
                                               data=np.ascontiguousarray(occ, dtype=np.int8).reshape(-1))
        self._write(topic, MsgType.OCCUPANCY_GRID, t_ns, msg)
    def write_path(self, topic: str | Topic, t_s: float, t_T: np.ndarray, p_T3: np.ndarray, q_T4: np.ndarray,
                   frame: str = FRAME_NED) -> None:
        """nav_msgs/Path: the poses ``p_T3`` [m] and ``q_T4`` (x, y, z, w) at times ``t_T`` [s] in ``frame``."""
        t_ns = _ns(t_s)
        t, p, q = np.asarray(t_T, float), np.asarray(p_T3, float), np.asarray(q_T4, float)
        if p.shape != (t.size, 3) or q.shape != (t.size, 4):
            raise LogError(f"path: need times (T,), positions (T, 3), quaternions (T, 4); got {t.shape}, {p.shape}, {q.shape}")
        ts = self._store.types
        poses = [ts["geometry_msgs/msg/PoseStamped"](
            header=self._header(_ns(ti), frame),
            pose=ts["geometry_msgs/msg/Pose"](position=ts["geometry_msgs/msg/Point"](x=pi[0], y=pi[1], z=pi[2]),
                                              orientation=self._q(qi)))
            for ti, pi, qi in zip(t.tolist(), p.tolist(), q.tolist())]
        msg = ts[MsgType.PATH.value](header=self._header(t_ns, frame), poses=poses)
        self._write(topic, MsgType.PATH, t_ns, msg)

    def write_checks(self, t_s: float, doc: dict) -> None:
        """std_msgs/String on /checks: the flight's figures and checks so far, as JSON."""
        t_ns = _ns(t_s)
        msg = self._store.types[MsgType.STRING.value](data=json.dumps(doc, allow_nan=True))
        self._write(Topic.CHECKS, MsgType.STRING, t_ns, msg)

    def write_json_metadata(self, name: str, doc: dict) -> None:
        """A metadata record ``name`` holding ``doc`` as JSON under key ``json``."""
        self._mcap.add_metadata(name, {"json": json.dumps(doc)})
