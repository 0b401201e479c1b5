"""FlightLogReader: typed records from our MCAP flight logs and from ROS 2 (db3 / mcap) bags.

Damage is reported, not hidden (:class:`LogIssues`, also issued as :class:`LogWarning`):

- **truncated** MCAP (a killed run, a cut download): the file is read sequentially; every complete
  chunk before the damage is returned, the warning gives the messages read and the bytes left
  unread. A file without the MCAP magic is a :class:`LogError`.
- **unknown message types**: a type whose schema ``rosbags`` cannot parse, or that no record class
  stands for, comes back as :class:`UnknownRecord` (raw CDR) and is counted per type.
- **missing topics**: :meth:`FlightLogReader.require` raises :class:`MissingTopicError` naming the
  topics present.
- **out-of-order / duplicated timestamps** (per topic, on the log time): counted; :meth:`read`
  returns each topic sorted by time with exact duplicate stamps dropped (the first kept), or raises
  :class:`LogError` with ``strict=True``.
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.logs.schema import (
    AdcRecord,
    ChecksRecord,
    FlowRecord,
    ImageRecord,
    ImuRecord,
    LogError,
    MsgType,
    OccupancyGridRecord,
    OdometryRecord,
    PathRecord,
    PointsRecord,
    RangeRecord,
    Record,
    SarWindowRecord,
    Topic,
    UnknownRecord,
    typestore,
)
from uavsar.measurements import FlowMeasurement, RangeMeasurement

__all__ = ["FlightLogReader", "LogIssues", "LogWarning", "MissingTopicError", "decode_points_N5"]


class LogWarning(UserWarning):
    """A damaged or unusual log that is still read (truncation, unknown types, time disorder)."""


class MissingTopicError(LogError):
    """A topic the caller needs is not in the log."""


@dataclass
class LogIssues:
    """What was wrong with a log, with counts (``as_dict`` goes into report.json)."""

    truncated: bool = False
    truncation_detail: str = ""
    n_messages: int = 0
    bytes_unread: int = 0
    unknown_types: Counter = field(default_factory=Counter)
    out_of_order: Counter = field(default_factory=Counter)
    duplicated: Counter = field(default_factory=Counter)
    decode_errors: Counter = field(default_factory=Counter)
    missing_topics: list[str] = field(default_factory=list)

    def messages(self) -> list[str]:
        """One human-readable line per issue."""
        out = []
        if self.truncated:
            out.append(f"truncated log: read {self.n_messages} messages in complete chunks, "
                       f"{self.bytes_unread} bytes unreadable ({self.truncation_detail})")
        for what, c in (("unknown message type", self.unknown_types), ("out-of-order timestamps on", self.out_of_order),
                        ("duplicated timestamps on", self.duplicated), ("undecodable messages on", self.decode_errors)):
            for k, n in sorted(c.items()):
                out.append(f"{what} {k}: {n} messages")
        if self.missing_topics:
            out.append(f"missing topics: {', '.join(self.missing_topics)}")
        return out

    def as_dict(self) -> dict:
        return {
            "truncated": self.truncated, "truncation_detail": self.truncation_detail,
            "n_messages": self.n_messages, "bytes_unread": self.bytes_unread,
            "unknown_types": dict(self.unknown_types), "out_of_order": dict(self.out_of_order),
            "duplicated": dict(self.duplicated), "decode_errors": dict(self.decode_errors),
            "missing_topics": list(self.missing_topics), "messages": self.messages(),
        }


@dataclass(frozen=True)
class _Raw:
    topic: str
    msgtype: str
    t_ns: int
    data: bytes


def decode_points_N5(msg) -> tuple[np.ndarray, str]:
    """PointCloud2 -> ``points_N5`` ``[x, y, z, velocity, snr]`` (float64) and the frame id.

    ``snr`` falls back to ``intensity`` (ti_mmwave_rospkg), then to zeros; ``velocity`` to
    ``doppler``. Raises LogError without x, y, z or a velocity field.
    """
    from radar_emulator.realdata import RealDataError, decode_pointcloud2

    try:
        pts = decode_pointcloud2(msg)
    except RealDataError as e:
        raise LogError(str(e)) from None
    names = set(pts.dtype.names or ())
    vel = next((k for k in ("velocity", "doppler") if k in names), None)
    if not {"x", "y", "z"} <= names or vel is None:
        raise LogError(f"point cloud fields {sorted(names)} lack x, y, z and velocity")
    snr = next((k for k in ("snr", "intensity") if k in names), None)
    cols = [pts[k].astype(np.float64) for k in ("x", "y", "z", vel)]
    cols.append(pts[snr].astype(np.float64) if snr else np.zeros(pts.shape[0]))
    return np.column_stack(cols).reshape(-1, 5), str(msg.header.frame_id)


def _xyz(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def _xyzw(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _to_record(topic: str, msgtype: str, t_s: float, msg) -> Record | None:
    """A typed record for the known types, None for others."""
    if msgtype == MsgType.IMU.value:
        q = _xyzw(msg.orientation)
        no_q = msg.orientation_covariance[0] == -1 or not np.any(q)
        return ImuRecord(t_s, _xyz(msg.linear_acceleration), _xyz(msg.angular_velocity), None if no_q else q)
    if msgtype == MsgType.POINTCLOUD2.value:
        pts, frame = decode_points_N5(msg)
        return PointsRecord(topic, t_s, pts, frame)
    if msgtype == MsgType.RADAR_CUBE.value:
        shape = (int(msg.n_chirps), int(msg.n_channels), int(msg.n_samples), 2)
        data = np.asarray(msg.data, dtype=np.int16)
        if data.size != int(np.prod(shape)):
            raise LogError(f"RadarCube data has {data.size} words, shape {shape[:3]} needs {int(np.prod(shape))}")
        iq = data.reshape(shape).astype(np.float32)
        adc = (iq[..., 0] + 1j * iq[..., 1]).astype(np.complex64)
        keys = ("start_freq_hz", "slope_hz_per_s", "sample_rate_hz", "idle_time_s", "ramp_end_time_s",
                "adc_start_time_s", "frame_period_s", "n_tx", "n_rx")
        return AdcRecord(topic, t_s, str(msg.radar_name), adc, {k: getattr(msg, k) for k in keys})
    if msgtype == MsgType.OPTICAL_FLOW.value:
        f = FlowMeasurement(
            t_s=t_s, integration_time_s=msg.integration_time_s, integrated_x_rad=msg.integrated_x_rad,
            integrated_y_rad=msg.integrated_y_rad, integrated_xgyro_rad=msg.integrated_xgyro_rad,
            integrated_ygyro_rad=msg.integrated_ygyro_rad, integrated_zgyro_rad=msg.integrated_zgyro_rad,
            quality=int(msg.quality), distance_m=msg.distance_m, valid=bool(msg.valid), reason=str(msg.reason),
            v_B_m_s=tuple(float(x) for x in _xyz(msg.velocity_body)),
        )
        return FlowRecord(t_s, f)
    if msgtype == MsgType.RANGE.value:
        d = float(msg.range)
        ok = bool(np.isfinite(d) and msg.min_range <= d <= msg.max_range)
        r = RangeMeasurement(t_s, d if ok else float("nan"), float(msg.min_range), float(msg.max_range),
                             100 if ok else 0, ok, "" if ok else f"range {d!r} invalid or outside limits")
        return RangeRecord(t_s, r)
    if msgtype == MsgType.ODOMETRY.value:
        from scipy.spatial.transform import Rotation

        q = _xyzw(msg.pose.pose.orientation)
        v_B = _xyz(msg.twist.twist.linear)
        return OdometryRecord(topic, t_s, _xyz(msg.pose.pose.position), Rotation.from_quat(q).apply(v_B), q,
                              str(msg.header.frame_id))
    if msgtype == MsgType.IMAGE.value:
        if msg.encoding != "32FC1":
            return None
        dt = np.dtype(">f4" if msg.is_bigendian else "<f4")
        rows = np.asarray(msg.data, np.uint8).reshape(msg.height, msg.step)[:, : 4 * msg.width]
        img = np.ascontiguousarray(rows).view(dt).reshape(msg.height, msg.width).astype(np.float32)
        return ImageRecord(topic, t_s, img, str(msg.header.frame_id))
    if msgtype == MsgType.OCCUPANCY_GRID.value:
        w, h = int(msg.info.width), int(msg.info.height)
        data = np.asarray(msg.data, dtype=np.int8)
        if data.size != w * h:
            raise LogError(f"OccupancyGrid data has {data.size} cells, {h} x {w} needs {w * h}")
        p = msg.info.origin.position
        return OccupancyGridRecord(topic, t_s, data.reshape(h, w).copy(), float(msg.info.resolution),
                                   np.array([p.x, p.y], float), str(msg.header.frame_id))
    if msgtype == MsgType.SAR_WINDOW.value:
        return SarWindowRecord(t_s, bool(msg.accepted), str(msg.reason), float(msg.t_start_s), float(msg.t_end_s),
                               int(msg.n_frames))
    if msgtype == MsgType.PATH.value and topic in (Topic.TRUTH_PATH.value, Topic.AUTOPILOT_PATH.value):
        poses = msg.poses
        t = np.array([ps.header.stamp.sec + 1e-9 * ps.header.stamp.nanosec for ps in poses], float)
        p = np.array([_xyz(ps.pose.position) for ps in poses], float).reshape(-1, 3)
        q = np.array([_xyzw(ps.pose.orientation) for ps in poses], float).reshape(-1, 4)
        return PathRecord(topic, t_s, t, p, q, str(msg.header.frame_id))
    if msgtype == MsgType.STRING.value and topic == Topic.CHECKS.value:
        import json

        return ChecksRecord(t_s, json.loads(msg.data))
    return None


MAX_LOG_BYTES = 4 * 2**30
"""Largest log a `FlightLogReader` opens [bytes] (4 GiB): it holds every message of the log in
memory. ``./dev fly`` logs 0.27 MB a second of flight (14.8 MB for 55 s, the down radar's first
8 chirp loops, no front cubes): 4 GiB is over four hours of it."""


class FlightLogReader:
    """Read a flight log: our ``.mcap`` files, or a ROS 2 bag (a folder with ``metadata.yaml`` and
    ``.db3`` / ``.mcap`` storage, or the ``.db3`` file inside it).

    Parameters
    ----------
    path : the log.
    strict : raise :class:`LogError` on out-of-order or duplicated timestamps and on truncation
        instead of warning.

    Attributes
    ----------
    issues : LogIssues
        Filled on opening (truncation, unknown types) and by :meth:`read` (time disorder).
    topics : dict[str, str]
        Topic -> message type of everything in the log.
    """

    def __init__(self, path: str | Path, *, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.issues = LogIssues()
        if not self.path.exists():
            raise LogError(f"no such log: {self.path}")
        size = self.path.stat().st_size if self.path.is_file() else sum(
            f.stat().st_size for f in self.path.iterdir() if f.is_file())
        if size > MAX_LOG_BYTES:
            raise LogError(f"{self.path.name}: {size} bytes, over the limit of {MAX_LOG_BYTES} (MAX_LOG_BYTES): the "
                           "reader holds a log's messages in memory; cut the log (mcap filter / ros2 bag convert)")
        self._store = typestore()
        if self.path.is_file() and self.path.suffix == ".mcap":
            self._raw = self._scan_mcap()
        else:
            self._raw = self._scan_rosbag2()
        self.issues.n_messages = len(self._raw)
        self.topics: dict[str, str] = {}
        for r in self._raw:
            self.topics.setdefault(r.topic, r.msgtype)
        for r in self._raw:
            if r.msgtype not in self._store.types:
                self.issues.unknown_types[r.msgtype] += 1
        self._warn([m for m in self.issues.messages()])
        if strict and self.issues.truncated:
            raise LogError(f"{self.path.name}: " + self.issues.messages()[0])

    # ------------------------------------------------------------------ scanning
    def _warn(self, lines: Iterable[str]) -> None:
        for line in lines:
            warnings.warn(f"{self.path.name}: {line}", LogWarning, stacklevel=3)

    def _register(self, name: str, encoding: str, data: bytes) -> None:
        if name in self._store.types or encoding != "ros2msg":
            return
        from rosbags.typesys import get_types_from_msg

        try:
            self._store.register(get_types_from_msg(data.decode(), name))
        except Exception:  # noqa: BLE001 - an unparsable schema is an unknown type, counted later
            pass

    def _scan_mcap(self) -> list[_Raw]:
        from mcap.records import Channel, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise LogError(f"{self.path.name}: not an MCAP file (no MCAP magic)")
            f.seek(0)
            schemas: dict[int, Schema] = {}
            channels: dict[int, tuple[str, str]] = {}
            raw: list[_Raw] = []
            footer = False
            ok_offset = 8
            try:
                for rec in StreamReader(f, emit_chunks=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                        self._register(rec.name, rec.encoding, rec.data)
                    elif isinstance(rec, Channel):
                        s = schemas.get(rec.schema_id)
                        channels[rec.id] = (rec.topic, s.name if s else "")
                    elif isinstance(rec, Message):
                        topic, mt = channels.get(rec.channel_id, (f"<channel {rec.channel_id}>", ""))
                        raw.append(_Raw(topic, mt, int(rec.log_time), bytes(rec.data)))
                    elif isinstance(rec, Footer):
                        footer = True
                    ok_offset = f.tell()
            except Exception as e:  # noqa: BLE001 - any decoding failure past here is truncation/damage
                self.issues.truncated = True
                self.issues.truncation_detail = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                self.issues.bytes_unread = max(0, size - ok_offset)
                return raw
        if not footer:
            self.issues.truncated = True
            self.issues.truncation_detail = "no footer (the writer was not closed)"
        return raw

    def _scan_rosbag2(self) -> list[_Raw]:
        from rosbags.rosbag2 import Reader

        folder = self.path.parent if self.path.is_file() else self.path
        if not (folder / "metadata.yaml").is_file():
            raise LogError(f"{self.path}: neither an .mcap file nor a ROS 2 bag folder with metadata.yaml")
        raw: list[_Raw] = []
        try:
            with Reader(folder) as reader:
                for c in reader.connections:
                    if c.msgdef and c.msgdef.data:
                        self._register(c.msgtype, "ros2msg", c.msgdef.data.encode())
                for conn, t_ns, data in reader.messages():
                    raw.append(_Raw(conn.topic, conn.msgtype, int(t_ns), bytes(data)))
        except Exception as e:  # noqa: BLE001
            if not raw:
                raise LogError(f"{folder.name}: unreadable ROS 2 bag ({type(e).__name__}: {e})") from None
            self.issues.truncated = True
            self.issues.truncation_detail = f"{type(e).__name__}: {e}"
        return raw

    # ------------------------------------------------------------------ access
    def require(self, topics: Iterable[str], *, optional: Iterable[str] = ()) -> None:
        """Raise :class:`MissingTopicError` if any of ``topics`` is absent; absent ``optional``
        topics are noted in ``issues.missing_topics`` (and warned)."""
        topics = [getattr(t, "value", t) for t in topics]
        missing = [t for t in topics if t not in self.topics]
        if missing:
            raise MissingTopicError(f"{self.path.name}: missing topics {missing}; present: {sorted(self.topics)}")
        opt = [getattr(t, "value", t) for t in optional if getattr(t, "value", t) not in self.topics]
        new = [t for t in opt if t not in self.issues.missing_topics]
        self.issues.missing_topics.extend(new)
        if new:
            self._warn([f"missing optional topics: {', '.join(new)}"])

    def records(self, topics: Iterable[str] | None = None) -> Iterator[Record]:
        """Records in file order (no sorting, no duplicate removal), optionally only ``topics``."""
        want = None if topics is None else {getattr(t, "value", t) for t in topics}
        for r in self._raw:
            if want is not None and r.topic not in want:
                continue
            rec = self._decode(r)
            if rec is not None:
                yield rec

    def _decode(self, r: _Raw) -> Record | None:
        t_s = r.t_ns * 1e-9
        if r.msgtype not in self._store.types:
            return UnknownRecord(r.topic, t_s, r.msgtype, r.data)
        try:
            msg = self._store.deserialize_cdr(r.data, r.msgtype)
            rec = _to_record(r.topic, r.msgtype, t_s, msg)
        except Exception:  # noqa: BLE001 - a corrupt message is counted, the rest is read
            self.issues.decode_errors[r.topic] += 1
            return None
        if rec is None:
            self.issues.unknown_types[r.msgtype] += 0  # known to rosbags, no record class: raw
            return UnknownRecord(r.topic, t_s, r.msgtype, r.data)
        return rec

    def read(self, topics: Iterable[str] | None = None) -> dict[str, list[Record]]:
        """Records grouped by topic, each sorted by time with duplicate stamps dropped.

        Out-of-order and duplicated stamps are counted per topic in ``issues`` and warned (or
        raise :class:`LogError` when ``strict``).
        """
        by_topic: dict[str, list[_Raw]] = {}
        want = None if topics is None else {getattr(t, "value", t) for t in topics}
        for r in self._raw:
            if want is None or r.topic in want:
                by_topic.setdefault(r.topic, []).append(r)
        out: dict[str, list[Record]] = {}
        lines = []
        for topic, rs in by_topic.items():
            t = np.array([r.t_ns for r in rs], dtype=np.int64)
            d = np.diff(t)
            n_back, n_dup = int(np.sum(d < 0)), 0
            order = np.argsort(t, kind="stable")
            ts = t[order]
            keep = np.concatenate(([True], np.diff(ts) != 0)) if ts.size else np.zeros(0, bool)
            n_dup = int(np.sum(~keep))
            if n_back:
                self.issues.out_of_order[topic] = n_back
                lines.append(f"out-of-order timestamps on {topic}: {n_back} messages (sorted)")
            if n_dup:
                self.issues.duplicated[topic] = n_dup
                lines.append(f"duplicated timestamps on {topic}: {n_dup} messages (first kept)")
            recs = [self._decode(rs[i]) for i in order[keep]]
            out[topic] = [x for x in recs if x is not None]
        if lines and self.strict:
            raise LogError(f"{self.path.name}: " + "; ".join(lines))
        self._warn(lines)
        return out
