"""PX4 ULog files (``.ulg``) read with pyulog: IMU, baro, mag, ekf2's estimate and its aid sources.

:func:`read_ulog` is the one reader of the format. It serves two uses: replaying a PX4 flight's
IMU, baro and mag through SITL ekf2 with radar data from another log (drawing the ULog's own ekf2
estimate beside the new one), and ekf2's consistency on a PX4 flight from its logged aid sources
(:func:`aid_source_summary`). See ``docs/logs.md`` ("PX4 ULogs").

Topics read (instance 0 of a multi-instance topic, or the lowest one logged; :attr:`UlogData.topics`
counts the instances):

================  =======================================================================
``imu``           ``sensor_combined`` (``gyro_rad``, ``accelerometer_m_s2``; the accelerometer's
                  time is ``timestamp + accelerometer_timestamp_relative``), else ``vehicle_imu``
                  (``delta_angle / delta_angle_dt``, ``delta_velocity / delta_velocity_dt`` at
                  ``timestamp_sample``: PX4's own conversion, ``sensors/voted_sensors_update.cpp``)
``baro``          ``vehicle_air_data`` (pressure, temperature, ISA altitude), else ``sensor_baro``
``mag``           ``vehicle_magnetometer``, else ``sensor_mag`` [gauss]
``ekf2``          ``vehicle_odometry``, else ``vehicle_local_position`` with ``vehicle_attitude``
                  slerped onto its stamps
``aid_sources``   every ``estimator_aid_src_*`` topic (``msg/EstimatorAidSource{1d,2d,3d}.msg``)
================  =======================================================================

Frames and units are PX4's, which are the project's at the autopilot boundary: NED world (``N``;
ekf2's local frame, its heading arbitrary when ekf2 has no heading source), FRD body (``B``), SI
units, magnetic field in gauss. Quaternions are returned in the project's order, **x, y, z, w**
(scalar last, ``harness.world.frames.quat_wxyz_to_xyzw``; PX4 logs w, x, y, z). Times are seconds
from the log's start (the ULog header's timestamp, :attr:`UlogData.t0_us`, microseconds since
boot), taken from ``timestamp_sample`` where a topic has one and it is set, else ``timestamp``.

What is warned (:class:`~harness.logs.reader.LogWarning`, one line each, also in
:attr:`UlogData.issues`): a file cut mid-message (PX4 killed in flight) or one pyulog stopped
reading early, with the bytes left and the samples read; data pyulog found corrupt and skipped;
rows with NaN or inf where a number is needed (dropped, counted per topic); rows out of time order
(sorted) and repeated stamps (dropped, the first kept; not for aid sources, whose rows are kept
so that their counts are ekf2's); a topic whose fields are not the expected ones (not read).
What is refused (:class:`UlogError`, one line naming the file): no such file, a directory, a file
over ``max_bytes``, an empty file, one without the ULog magic, one whose formats nest without end
or flatten to more than :data:`MAX_FORMAT_FIELDS` fields, subscriptions that expand to more than
:data:`MAX_SUBSCRIBED_FIELDS`, one pyulog reads over and over (:data:`READ_BUDGET_FACTOR`), one
with no logged data at all.

pyulog parses the whole file into memory; only the topics above are kept (the others are skipped
as they are read), so memory grows with those topics, and the file size is bounded
(:data:`MAX_ULOG_BYTES`). pyulog prints its own diagnostics on stdout; the reader captures them
(``contextlib.redirect_stdout``, process-wide while a file is parsed) and warns with them instead.
"""

from __future__ import annotations

import contextlib
import io
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.logs.reader import LogWarning
from harness.logs.schema import LogError
from harness.world.frames import quat_wxyz_to_xyzw
from uavsar.consistency import nis_mean_band

__all__ = [
    "AID_SOURCE_PREFIX",
    "MAX_FORMAT_FIELDS",
    "MAX_MESSAGES",
    "MAX_SUBSCRIBED_FIELDS",
    "MAX_ULOG_BYTES",
    "READ_BUDGET_EXTRA_BYTES",
    "READ_BUDGET_FACTOR",
    "AidSource",
    "BaroSeries",
    "Ekf2Estimate",
    "ImuSeries",
    "LoggedMessage",
    "MagSeries",
    "UlogData",
    "UlogError",
    "aid_source_summary",
    "read_ulog",
    "read_ulog_topics",
]

MAX_ULOG_BYTES = 2 * 2**30
"""Largest ULog :func:`read_ulog` opens [bytes] (2 GiB). pyulog parses every message in Python
(about 15-20 MB/s on this 2-core machine, so 2 GiB is a few minutes) and keeps the topics read in
memory. A PX4 SITL log at full rate grows by 0.22 MB a second of flight (5.5 MB for 25 s, v1.15.3),
so 2 GiB is over two hours of it; logs from hardware, at the default profile's rates, are smaller."""

MAX_FORMAT_FIELDS = 65_536
"""Most fields one message format may flatten to (nested types and arrays expanded). pyulog
bounds each array at 65,535 elements but not their nesting: two 20-byte formats nesting arrays of
65,535 elements would ask for 4e9 fields (memory without end). PX4's largest topics flatten to a
few hundred fields (``ulog_stream`` 256, ``esc_status`` 144 in the logs of the tests)."""

MAX_SUBSCRIBED_FIELDS = 1_000_000
"""Most fields all of a log's subscriptions may flatten to together: pyulog expands the format of
every subscription it meets, kept or not, so a small file repeating one large subscription could
ask for hours of work. PX4's logs subscribe 40-100 topics of 1,000-4,000 fields in all (3,805 in the
full v1.15.3 SITL hover log the tests' one was cut from, 1,168 in pyulog's ``sample.ulg``)."""

MAX_MESSAGES = 200
"""Logged text messages (PX4's console ``mavlink_log`` / ``PX4_INFO`` lines) kept in
:attr:`UlogData.messages`, the first ones; :attr:`UlogData.n_messages` counts all."""

READ_BUDGET_FACTOR = 16
"""pyulog may read a file at most ``READ_BUDGET_FACTOR * size + READ_BUDGET_EXTRA_BYTES`` bytes in
all before the reader gives up (:class:`UlogError`). A sound file is read once (plus 7 bytes in
512 where pyulog searches for a sync record); a damaged one is re-read where pyulog steps through
the damage a byte at a time, each step reading one record's claimed length (up to 64 KiB); and a
record claiming more bytes than are left inside the definitions sends pyulog 1.3.0 backwards for
ever (a 60 kB cut log with 17 changed bytes grew to 8 GB). The budget ends that loop and bounds the
memory it fills, and leaves room for pyulog to step over a few kilobytes of damage."""

READ_BUDGET_EXTRA_BYTES = 4 * 2**20
"""See :data:`READ_BUDGET_FACTOR` (4 MiB: 64 steps of 64 KiB, some hundreds of bytes of damage in a
small file, where the endless loop then ends within about a second; in a large file the factor
gives more room)."""

AID_SOURCE_PREFIX = "estimator_aid_src_"
"""Name prefix of ekf2's aid-source topics (``estimator_aid_src_ev_vel``, ``..._optical_flow``)."""

_RELATIVE_TIMESTAMP_INVALID = 2**31 - 1
"""``sensor_combined.RELATIVE_TIMESTAMP_INVALID``: the accelerometer part of the row is invalid."""

_BASIC_TYPES = frozenset(("int8_t", "uint8_t", "int16_t", "uint16_t", "int32_t", "uint32_t", "int64_t", "uint64_t",
                          "float", "double", "bool", "char"))
"""The ULog format's basic field types (PX4 dev guide, "ULog File Format": Format message)."""

_IMU_TOPICS = ("sensor_combined", "vehicle_imu")
_BARO_TOPICS = ("vehicle_air_data", "sensor_baro")
_MAG_TOPICS = ("vehicle_magnetometer", "sensor_mag")
_EKF2_TOPICS = ("vehicle_odometry", "vehicle_local_position", "vehicle_attitude")
_TOPICS = frozenset(_IMU_TOPICS + _BARO_TOPICS + _MAG_TOPICS + _EKF2_TOPICS)

# vehicle_odometry.velocity_frame (msg/VehicleOdometry.msg, v1.14+)
_VEL_FRAME_NED, _VEL_FRAME_FRD, _VEL_FRAME_BODY_FRD = 1, 2, 3


class UlogError(LogError):
    """A ULog that cannot be read: one line naming the file and what is wrong."""


# --------------------------------------------------------------------------------------------
# What the reader returns
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImuSeries:
    """IMU samples in body FRD: ``gyro_B_rad_s`` (T, 3) at ``t_s`` (T,), ``accel_B_m_s2`` (T, 3)
    (specific force) at ``t_accel_s`` (T,), and each one's averaging period ``gyro_dt_s``,
    ``accel_dt_s`` (T,) [s]. ``topic``: ``sensor_combined`` or ``vehicle_imu``."""

    topic: str
    t_s: np.ndarray
    gyro_B_rad_s: np.ndarray
    t_accel_s: np.ndarray
    accel_B_m_s2: np.ndarray
    gyro_dt_s: np.ndarray
    accel_dt_s: np.ndarray


@dataclass(frozen=True)
class BaroSeries:
    """Barometer: static ``pressure_pa`` and ``temperature_c`` (T,) at ``t_s``; ``alt_m`` (T,),
    PX4's ISA altitude above MSL with ``SENS_BARO_QNH``, from ``vehicle_air_data`` only (None for
    ``sensor_baro``)."""

    topic: str
    t_s: np.ndarray
    pressure_pa: np.ndarray
    temperature_c: np.ndarray
    alt_m: np.ndarray | None


@dataclass(frozen=True)
class MagSeries:
    """Magnetometer: ``mag_B_gauss`` (T, 3), body FRD, at ``t_s``."""

    topic: str
    t_s: np.ndarray
    mag_B_gauss: np.ndarray


@dataclass(frozen=True)
class Ekf2Estimate:
    """ekf2's estimate as the log has it: position ``p_N`` [m] and velocity ``v_N`` [m/s] (T, 3)
    in ekf2's local NED frame at ``t_s``; attitude ``q_NB_xyzw`` (T, 4, body FRD -> NED, x, y, z,
    w, unit norm) and the body velocity ``v_B = R_NB^T v_N`` (T, 3) where the log has the
    attitude (else None); ``heading_rad`` (T,) when ``vehicle_local_position`` gives one.

    ``topic``: ``vehicle_odometry``, or ``vehicle_local_position+vehicle_attitude`` (the
    attitude slerped onto the position's stamps), or ``vehicle_local_position`` alone (no usable
    ``vehicle_attitude``). ``n_outside_attitude``: position rows dropped because they lie outside
    the attitude's time span (ekf2 publishes its position before its attitude: 0.66 s of a PX4
    v1.15 SITL log; not warned, as every log has some)."""

    topic: str
    t_s: np.ndarray
    p_N: np.ndarray
    v_N: np.ndarray
    q_NB_xyzw: np.ndarray | None
    v_B: np.ndarray | None
    heading_rad: np.ndarray | None
    n_outside_attitude: int = 0


@dataclass(frozen=True)
class AidSource:
    """One ekf2 aid source (``estimator_aid_src_*``, instance 0), every logged row in time order.

    ``t_s`` (T,): the measurement's time (``timestamp_sample``, on ekf2's delayed horizon);
    ``observation``, ``observation_variance``, ``innovation`` (``state - observation``),
    ``innovation_variance`` (``H P H^T + R`` with the prior ``P``), ``test_ratio``
    (``innovation^2 / (gate^2 innovation_variance)``): (T, dof); ``fused``,
    ``innovation_rejected`` (T,) bool. Values are as logged: rows that were not fused may hold NaN.
    Logs whose flags are per axis (``fused[0]``...) give ``fused`` when every axis was fused and
    ``innovation_rejected`` when any was rejected."""

    topic: str
    t_s: np.ndarray
    observation: np.ndarray
    observation_variance: np.ndarray
    innovation: np.ndarray
    innovation_variance: np.ndarray
    test_ratio: np.ndarray
    fused: np.ndarray
    innovation_rejected: np.ndarray

    @property
    def dof(self) -> int:
        """Components of the innovation (1, 2 or 3)."""
        return int(self.innovation.shape[1])

    @property
    def name(self) -> str:
        """The topic without ``estimator_aid_src_`` (``ev_vel``, ``optical_flow``)."""
        return self.topic.removeprefix(AID_SOURCE_PREFIX)


@dataclass(frozen=True)
class LoggedMessage:
    """A text message of the log (PX4_INFO / mavlink_log lines): time, level (``INFO``...), text."""

    t_s: float
    level: str
    text: str


@dataclass(frozen=True)
class UlogData:
    """What :func:`read_ulog` read from one ULog (see the module docstring for topics and frames).

    ``t0_us``: the log's start (ULog header, microseconds since boot), the zero of every ``t_s``;
    ``duration_s``: to the last data message read. ``params``: the initial parameters;
    ``version``: ``ver_sw``, ``ver_sw_release``, ``sys_name`` and the like as logged, with
    ``px4_version`` (``v1.15.3``) for release builds. ``dropouts_ms``: total time the logger
    dropped data (``n_dropouts`` times). ``messages``: the first :data:`MAX_MESSAGES` text
    messages of ``n_messages``. ``topics``: instances of each topic the reader looked at that the
    log holds; ``all_topics``: every topic the log subscribes. ``issues``: the warnings issued;
    ``truncated``: the file ends inside a message or pyulog stopped before its end."""

    path: Path
    t0_us: int
    duration_s: float
    imu: ImuSeries | None
    baro: BaroSeries | None
    mag: MagSeries | None
    ekf2: Ekf2Estimate | None
    aid_sources: dict[str, AidSource]
    params: dict[str, int | float]
    version: dict[str, str | int]
    dropouts_ms: int
    n_dropouts: int
    messages: tuple[LoggedMessage, ...]
    n_messages: int
    topics: dict[str, int]
    all_topics: tuple[str, ...]
    issues: tuple[str, ...] = field(default=())
    truncated: bool = False


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------
class _FieldBudgetExceeded(Exception):
    """The log's subscriptions flatten to more than MAX_SUBSCRIBED_FIELDS fields (ends pyulog's parse)."""


class _TopicFilter:
    """pyulog's ``message_name_filter_list``: asked ``name in filter`` for every subscription of
    the log, after pyulog expanded its format; answers for the topics read, records every name it
    is asked about and stops the parse past :data:`MAX_SUBSCRIBED_FIELDS` expanded fields."""

    def __init__(self, sizes: dict[str, int], topics: frozenset[str] | None = None) -> None:
        self.seen: set[str] = set()
        self.sizes = sizes
        self.fields = 0
        self.topics = topics
        """The topics read: None, those `read_ulog` uses (``_TOPICS`` and the aid sources)."""

    def __contains__(self, name: object) -> bool:
        name = str(name)
        self.seen.add(name)
        self.fields += self.sizes.get(name, 0)
        if self.fields > MAX_SUBSCRIBED_FIELDS:
            raise _FieldBudgetExceeded
        if self.topics is not None:
            return name in self.topics
        return name in _TOPICS or name.startswith(AID_SOURCE_PREFIX)


class _ReadBudgetExceeded(Exception):
    """pyulog read more than READ_BUDGET_FACTOR times the file (not one of the exceptions pyulog
    catches itself, so it ends the parse)."""


class _TrackedFile:
    """The binary file handed to pyulog, recording where its reads end (pyulog stops silently at
    a message cut short, the file truncated, and at some damage, an unreadable record) and
    bounding how much it reads in all (:data:`READ_BUDGET_FACTOR`)."""

    def __init__(self, fh: io.BufferedReader, budget: int) -> None:
        self._fh = fh
        self.budget = budget
        self.total = 0
        self.pos = 0
        self.end = 0
        self.last = (0, 0, 0)
        self.prev = (0, 0, 0)

    def read(self, n: int = -1) -> bytes:
        b = self._fh.read(n)
        self.total += len(b)
        if self.total > self.budget:
            raise _ReadBudgetExceeded
        self.prev, self.last = self.last, (self.pos, n, len(b))
        self.pos += len(b)
        self.end = max(self.end, self.pos)
        return b

    def seek(self, offset: int, whence: int = 0) -> int:
        self.pos = self._fh.seek(offset, whence)
        return self.pos

    def tell(self) -> int:
        return self.pos

    def close(self) -> None:
        """pyulog closes the file it was given; the reader closes it itself."""

    def cut_at(self, size: int) -> int | None:
        """Byte offset of the message the file ends inside, or None when the last read ended at a
        message boundary (a read of a 3-byte header that found the end of the file)."""
        start, asked, got = self.last
        if asked <= 0 or got >= asked or (asked == 3 and got == 0 and start == size):
            return None
        return start if asked == 3 else self.prev[0]


def _check_formats(formats: dict, where: str) -> dict[str, int]:
    """Refuse formats that nest themselves or flatten to more than MAX_FORMAT_FIELDS fields
    (before pyulog expands them), so a small file cannot ask for unbounded memory; the number of
    fields each format flattens to."""
    sizes: dict[str, int] = {}
    visiting: set[str] = set()

    def flat(name: str) -> int:
        if name in sizes:
            return sizes[name]
        if name in visiting:
            raise UlogError(f"{where}: message format {name[:60]!r} contains itself: not a ULog PX4 wrote")
        fmt = formats.get(name)
        if fmt is None:
            return 0  # pyulog reports the missing format as corruption
        visiting.add(name)
        n = 0
        for type_name, array_size, _ in fmt.fields:
            n += max(int(array_size), 1) * (1 if type_name in _BASIC_TYPES else flat(type_name))
            if n > MAX_FORMAT_FIELDS:
                raise UlogError(f"{where}: message format {name[:60]!r} flattens to over {MAX_FORMAT_FIELDS} fields "
                                "(MAX_FORMAT_FIELDS): not a ULog PX4 wrote")
        visiting.discard(name)
        sizes[name] = n
        return n

    try:
        for name in formats:
            flat(name)
    except RecursionError:
        raise UlogError(f"{where}: message formats nest over {sys.getrecursionlimit()} deep: not a ULog PX4 wrote") from None
    return sizes


def _parse(p: Path, where: str, header_only: bool, topic_filter: _TopicFilter | None):
    """pyulog on ``p``, its stdout captured; pyulog's refusals become UlogError."""
    from pyulog import ULog
    from pyulog.exceptions import ULogException

    out = io.StringIO()
    size = p.stat().st_size
    try:
        fh = open(p, "rb")  # noqa: SIM115 - closed by the with below; an open error gets its own message
    except OSError as e:
        raise UlogError(f"{where}: cannot open it: {e.strerror or e}") from None
    with fh:
        tracked = _TrackedFile(fh, READ_BUDGET_FACTOR * size + READ_BUDGET_EXTRA_BYTES)
        try:
            with contextlib.redirect_stdout(out):
                ulog = ULog(tracked, topic_filter, disable_str_exceptions=True, parse_header_only=header_only)
        except ULogException as e:
            raise UlogError(f"{where}: not a readable ULog ({e})") from None
        except _FieldBudgetExceeded:
            raise UlogError(f"{where}: its subscriptions expand to over {MAX_SUBSCRIBED_FIELDS} fields "
                            "(MAX_SUBSCRIBED_FIELDS): not a ULog PX4 wrote") from None
        except _ReadBudgetExceeded:
            raise UlogError(f"{where}: damaged ULog: pyulog read over {tracked.budget} bytes of this {size}-byte "
                            "file without reaching its end (READ_BUDGET_FACTOR)") from None
        except RecursionError:
            raise UlogError(f"{where}: message formats nest without end: not a ULog PX4 wrote") from None
        # pyulog seeks back over damage a record's claimed length, which can fall before the
        # file's start (EINVAL); it catches its other parse errors itself and flags corruption
        except OSError as e:
            raise UlogError(f"{where}: damaged ULog: pyulog failed with {type(e).__name__}: {str(e)[:120]}") from None
    printed = [" ".join(line.split()) for line in out.getvalue().splitlines() if line.strip()]
    return ulog, tracked, printed


def read_ulog(path: str | Path, *, max_bytes: int | None = None) -> UlogData:
    """Read a PX4 ULog: IMU, baro, mag, ekf2's estimate and aid sources, parameters, version,
    dropouts and text messages (module docstring: topics, frames, what is warned and refused).

    Parameters
    ----------
    path : the ``.ulg`` file.
    max_bytes : the largest file read; None: :data:`MAX_ULOG_BYTES`.

    Raises
    ------
    UlogError
        A file that is missing, a directory, empty, over ``max_bytes``, not a ULog, or holds no
        logged data; one line naming the file.
    """
    p, where, size = _checked_file(path, max_bytes)
    head, _, _ = _parse(p, where, True, None)
    topic_filter = _TopicFilter(_check_formats(head.message_formats, where))
    ulog, tracked, printed = _parse(p, where, False, topic_filter)
    if not topic_filter.seen:
        raise UlogError(f"{where}: no logged topics ({size} bytes; the file ends in or right after its definitions)")
    return _ulog_data(p, size, ulog, tracked, printed, topic_filter.seen)


def read_ulog_topics(path: str | Path, topics, *, max_bytes: int | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The field arrays of ``topics`` (instance 0) as pyulog names them (``innovation[0]``, ...),
    read with `read_ulog`'s checks and limits; a topic the log lacks is absent. For a consumer that
    needs topics or fields `UlogData` does not carry (the field-log replay reads ekf2's event and
    status flags). Raises UlogError as `read_ulog`."""
    p, where, _ = _checked_file(path, max_bytes)
    head, _, _ = _parse(p, where, True, None)
    ulog, _, _ = _parse(p, where, False, _TopicFilter(_check_formats(head.message_formats, where), frozenset(topics)))
    return {d.name: {k: np.asarray(v) for k, v in d.data.items()} for d in ulog.data_list if d.multi_id == 0}


def _checked_file(path: str | Path, max_bytes: int | None) -> tuple[Path, str, int]:
    """``(path, its name for messages, size)`` of a file the reader may open, else UlogError."""
    p = Path(path)
    where = p.name or str(p)
    max_bytes = MAX_ULOG_BYTES if max_bytes is None else int(max_bytes)
    if not p.exists():
        raise UlogError(f"{p}: no such file")
    if p.is_dir():
        raise UlogError(f"{where}: is a directory, not a ULog file")
    size = p.stat().st_size
    if size == 0:
        raise UlogError(f"{where}: empty file (0 bytes), not a ULog")
    if size > max_bytes:
        raise UlogError(f"{where}: {size} bytes, over the limit of {max_bytes} (MAX_ULOG_BYTES): pyulog holds the "
                        "log in memory; log fewer topics (SDLOG_PROFILE) or shorter sessions")
    return p, where, size


def _ulog_data(p: Path, size: int, ulog, tracked: _TrackedFile, printed: list[str], seen: set[str]) -> UlogData:
    """`UlogData` from pyulog's parse (`read_ulog`'s second half)."""
    where = p.name or str(p)
    issues: list[str] = []
    t0_us = int(ulog.start_timestamp)
    datasets: dict[str, list] = {}
    for d in ulog.data_list:
        if "timestamp" not in d.data:
            issues.append(f"{d.name}: no 'timestamp' field: not read")
            continue
        datasets.setdefault(d.name, []).append(d)
    for v in datasets.values():
        v.sort(key=lambda d: d.multi_id)
    topics = {name: len(v) for name, v in sorted(datasets.items())}
    n_rows = sum(len(d.data["timestamp"]) for v in datasets.values() for d in v)

    truncated = False
    cut = tracked.cut_at(size)
    if cut is not None:
        truncated = True
        issues.append(f"truncated log: the file ends inside a message at byte {cut} of {size} "
                      f"({size - cut} bytes unread); read {n_rows} samples of {len(topics)} topics "
                      f"up to t = {(ulog.last_timestamp - t0_us) * 1e-6:.3f} s")
    elif tracked.end < size:
        truncated = True
        issues.append(f"pyulog stopped reading at byte {tracked.end} of {size} ({size - tracked.end} bytes unread, "
                      f"an unreadable record); read {n_rows} samples of {len(topics)} topics up to "
                      f"t = {(ulog.last_timestamp - t0_us) * 1e-6:.3f} s")
    if ulog.file_corruption:
        said = f" ({'; '.join(printed)[:200]})" if printed else ""
        issues.append(f"pyulog found corrupt data and skipped it{said}")
    elif printed:
        issues.append(f"pyulog: {'; '.join(printed)[:200]}")

    def first(name: str):
        return datasets[name][0] if name in datasets else None

    imu = _first_usable([("sensor_combined", _imu_from_sensor_combined), ("vehicle_imu", _imu_from_vehicle_imu)],
                        first, t0_us, issues)
    baro = _first_usable([("vehicle_air_data", _baro_from_air_data), ("sensor_baro", _baro_from_sensor_baro)],
                         first, t0_us, issues)
    mag = _first_usable([("vehicle_magnetometer", _mag_from_vehicle_magnetometer),
                         ("sensor_mag", _mag_from_sensor_mag)], first, t0_us, issues)
    ekf2 = _first_usable([("vehicle_odometry", _ekf2_from_odometry),
                          ("vehicle_local_position", lambda d, t0, iss: _ekf2_from_local_position(
                              d, first("vehicle_attitude"), t0, iss))], first, t0_us, issues)
    aid: dict[str, AidSource] = {}
    for name in sorted(n for n in datasets if n.startswith(AID_SOURCE_PREFIX)):
        try:
            aid[name] = _aid_source(first(name), t0_us, issues)
        except _Layout as e:
            issues.append(f"{name}: {e}: not read")

    msgs = [(int(m.timestamp), m.log_level_str(), str(m.message)) for m in ulog.logged_messages]
    msgs += [(int(m.timestamp), m.log_level_str(), str(m.message))
             for v in ulog.logged_messages_tagged.values() for m in v]
    msgs.sort(key=lambda m: m[0])
    messages = tuple(LoggedMessage((ts - t0_us) * 1e-6, lvl, txt) for ts, lvl, txt in msgs[:MAX_MESSAGES])

    version: dict[str, str | int] = {k: ulog.msg_info_dict[k] for k in
                                     ("ver_sw", "ver_sw_release", "ver_sw_branch", "ver_hw", "ver_hw_subtype",
                                      "sys_name", "sys_os_name", "sys_os_ver", "sys_toolchain")
                                     if k in ulog.msg_info_dict}
    px4_version = ulog.get_version_info_str() if isinstance(ulog.msg_info_dict.get("ver_sw_release"), int) else None
    if px4_version:
        version["px4_version"] = px4_version

    for line in issues:
        warnings.warn(f"{where}: {line}", LogWarning, stacklevel=2)
    return UlogData(
        path=p, t0_us=t0_us, duration_s=(int(ulog.last_timestamp) - t0_us) * 1e-6,
        imu=imu, baro=baro, mag=mag, ekf2=ekf2, aid_sources=aid,
        params={str(k): v for k, v in ulog.initial_parameters.items()},
        version=version,
        dropouts_ms=int(sum(int(d.duration) for d in ulog.dropouts)), n_dropouts=len(ulog.dropouts),
        messages=messages, n_messages=len(msgs), topics=topics, all_topics=tuple(sorted(seen)),
        issues=tuple(issues), truncated=truncated,
    )


# --------------------------------------------------------------------------------------------
# One topic at a time
# --------------------------------------------------------------------------------------------
class _Layout(Exception):
    """A topic whose fields are not the ones expected (an older or newer message definition)."""


def _first_usable(candidates: list[tuple[str, Callable]], first: Callable, t0_us: int, issues: list[str]):
    for name, build in candidates:
        d = first(name)
        if d is None:
            continue
        try:
            return build(d, t0_us, issues)
        except _Layout as e:
            issues.append(f"{name}: {e}: not read")
    return None


def _col(d, name: str) -> np.ndarray:
    if name not in d.data:
        raise _Layout(f"no field {name!r} (fields: {', '.join(list(d.data)[:12])}...)")
    return np.asarray(d.data[name], dtype=np.float64)


def _vec(d, name: str, n: int) -> np.ndarray:
    return np.stack([_col(d, f"{name}[{i}]") for i in range(n)], axis=1)


def _times_s(d, t0_us: int, *, sample: bool = True) -> np.ndarray:
    """Seconds from t0: ``timestamp_sample`` where the topic has it and it is set, else ``timestamp``."""
    t = np.asarray(d.data["timestamp"]).astype(np.int64)
    if sample and "timestamp_sample" in d.data:
        ts = np.asarray(d.data["timestamp_sample"]).astype(np.int64)
        t = np.where(ts != 0, ts, t)
    return (t - t0_us) * 1e-6


def _clean(topic: str, t: np.ndarray, cols: dict[str, np.ndarray], issues: list[str], *,
           finite: tuple[str, ...] | None = None, dedup: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Drop rows with NaN / inf in the named columns, sort by time, drop repeated stamps; count each."""
    n0 = len(t)
    names = tuple(cols) if finite is None else finite
    if names and n0:
        ok = np.ones(n0, bool)
        for k in names:
            c = cols[k]
            ok &= np.isfinite(c).all(axis=1) if c.ndim == 2 else np.isfinite(c)
        if not ok.all():
            issues.append(f"{topic}: {int((~ok).sum())} of {n0} rows with NaN or inf in {', '.join(names)} dropped")
            t = t[ok]
            cols = {k: v[ok] for k, v in cols.items()}
    if len(t) > 1 and np.any(np.diff(t) < 0):
        n_back = int(np.sum(np.diff(t) < 0))
        order = np.argsort(t, kind="stable")
        t = t[order]
        cols = {k: v[order] for k, v in cols.items()}
        issues.append(f"{topic}: {n_back} rows out of time order (sorted)")
    if len(t) > 1:
        rep = np.concatenate([[False], np.diff(t) == 0])
        if rep.any():
            if dedup:
                t = t[~rep]
                cols = {k: v[~rep] for k, v in cols.items()}
                issues.append(f"{topic}: {int(rep.sum())} rows with a repeated time stamp dropped (the first kept)")
            else:
                issues.append(f"{topic}: {int(rep.sum())} rows with a repeated time stamp (kept)")
    return t, cols


def _imu_from_sensor_combined(d, t0_us: int, issues: list[str]) -> ImuSeries:
    t = _times_s(d, t0_us, sample=False)  # sensor_combined.timestamp is the gyro's sample time
    rel = _col(d, "accelerometer_timestamp_relative")
    invalid = rel == _RELATIVE_TIMESTAMP_INVALID
    cols = {"gyro": _vec(d, "gyro_rad", 3), "accel": _vec(d, "accelerometer_m_s2", 3),
            "t_accel": t + np.where(invalid, np.nan, rel) * 1e-6,
            "gyro_dt": _col(d, "gyro_integral_dt") * 1e-6, "accel_dt": _col(d, "accelerometer_integral_dt") * 1e-6}
    if invalid.any():
        issues.append(f"sensor_combined: {int(invalid.sum())} rows with the accelerometer marked invalid "
                      "(RELATIVE_TIMESTAMP_INVALID)")
    t, c = _clean("sensor_combined", t, cols, issues)
    return ImuSeries("sensor_combined", t, c["gyro"], c["t_accel"], c["accel"], c["gyro_dt"], c["accel_dt"])


def _imu_from_vehicle_imu(d, t0_us: int, issues: list[str]) -> ImuSeries:
    t = _times_s(d, t0_us)
    dta = _col(d, "delta_angle_dt") * 1e-6
    dtv = _col(d, "delta_velocity_dt") * 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):  # dt = 0: inf / NaN, dropped as non-finite
        gyro = _vec(d, "delta_angle", 3) / dta[:, None]
        accel = _vec(d, "delta_velocity", 3) / dtv[:, None]
    t, c = _clean("vehicle_imu", t, {"gyro": gyro, "accel": accel, "gyro_dt": dta, "accel_dt": dtv}, issues)
    return ImuSeries("vehicle_imu", t, c["gyro"], t.copy(), c["accel"], c["gyro_dt"], c["accel_dt"])


def _baro_from_air_data(d, t0_us: int, issues: list[str]) -> BaroSeries:
    cols = {"p": _col(d, "baro_pressure_pa"), "T": _col(d, "baro_temp_celcius"), "alt": _col(d, "baro_alt_meter")}
    t, c = _clean("vehicle_air_data", _times_s(d, t0_us), cols, issues)
    return BaroSeries("vehicle_air_data", t, c["p"], c["T"], c["alt"])


def _baro_from_sensor_baro(d, t0_us: int, issues: list[str]) -> BaroSeries:
    cols = {"p": _col(d, "pressure"), "T": _col(d, "temperature")}
    t, c = _clean("sensor_baro", _times_s(d, t0_us), cols, issues)
    return BaroSeries("sensor_baro", t, c["p"], c["T"], None)


def _mag_from_vehicle_magnetometer(d, t0_us: int, issues: list[str]) -> MagSeries:
    t, c = _clean("vehicle_magnetometer", _times_s(d, t0_us), {"m": _vec(d, "magnetometer_ga", 3)}, issues)
    return MagSeries("vehicle_magnetometer", t, c["m"])


def _mag_from_sensor_mag(d, t0_us: int, issues: list[str]) -> MagSeries:
    m = np.stack([_col(d, "x"), _col(d, "y"), _col(d, "z")], axis=1)
    t, c = _clean("sensor_mag", _times_s(d, t0_us), {"m": m}, issues)
    return MagSeries("sensor_mag", t, c["m"])


def _unit_xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """PX4's w, x, y, z -> x, y, z, w, normalised (float32 in the log: |q| = 1 to ~1e-7)."""
    q = quat_wxyz_to_xyzw(q_wxyz)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _ekf2_from_odometry(d, t0_us: int, issues: list[str]) -> Ekf2Estimate:
    from scipy.spatial.transform import Rotation

    cols = {"p": _vec(d, "position", 3), "q": _vec(d, "q", 4), "v": _vec(d, "velocity", 3),
            "frame": _col(d, "velocity_frame")}
    t, c = _clean("vehicle_odometry", _times_s(d, t0_us), cols, issues)
    known = np.isin(c["frame"], (_VEL_FRAME_NED, _VEL_FRAME_FRD, _VEL_FRAME_BODY_FRD))
    if not known.all():
        issues.append(f"vehicle_odometry: {int((~known).sum())} of {len(t)} rows with velocity_frame unknown dropped")
        t = t[known]
        c = {k: v[known] for k, v in c.items()}
    if not len(t):
        return Ekf2Estimate("vehicle_odometry", t, c["p"], c["v"], np.zeros((0, 4)), c["v"], None)
    q = _unit_xyzw(c["q"])
    R = Rotation.from_quat(q)
    body = c["frame"] == _VEL_FRAME_BODY_FRD
    v_N = np.where(body[:, None], R.apply(c["v"]), c["v"])
    v_B = np.where(body[:, None], c["v"], R.inv().apply(c["v"]))
    return Ekf2Estimate("vehicle_odometry", t, c["p"], v_N, q, v_B, None)


def _ekf2_from_local_position(d, att, t0_us: int, issues: list[str]) -> Ekf2Estimate:
    from scipy.spatial.transform import Rotation, Slerp

    topic = "vehicle_local_position"
    cols = {"p": np.stack([_col(d, k) for k in ("x", "y", "z")], axis=1),
            "v": np.stack([_col(d, k) for k in ("vx", "vy", "vz")], axis=1)}
    heading_key = "heading" if "heading" in d.data else "yaw" if "yaw" in d.data else None
    if heading_key:
        cols["heading"] = _col(d, heading_key)
    t, c = _clean(topic, _times_s(d, t0_us), cols, issues, finite=("p", "v"))
    heading = c.get("heading")
    if heading is not None and not np.isfinite(heading).all():
        issues.append(f"{topic}: {int((~np.isfinite(heading)).sum())} of {len(t)} headings NaN (kept as NaN: "
                      "ekf2 had no heading then)")
    if att is None:
        return Ekf2Estimate(topic, t, c["p"], c["v"], None, None, heading)
    try:
        ta, ca = _clean("vehicle_attitude", _times_s(att, t0_us), {"q": _vec(att, "q", 4)}, issues)
    except _Layout as e:
        issues.append(f"vehicle_attitude: {e}: not read")
        return Ekf2Estimate(topic, t, c["p"], c["v"], None, None, heading)
    if len(ta) < 2:
        issues.append(f"vehicle_attitude: {len(ta)} usable samples, too few to interpolate: no attitude")
        return Ekf2Estimate(topic, t, c["p"], c["v"], None, None, heading)
    inside = (t >= ta[0]) & (t <= ta[-1])
    n_out = int((~inside).sum())
    if n_out:
        t = t[inside]
        c = {k: v[inside] for k, v in c.items()}
        heading = c.get("heading")
    name = f"{topic}+vehicle_attitude"
    if not len(t):
        return Ekf2Estimate(name, t, c["p"], c["v"], np.zeros((0, 4)), np.zeros((0, 3)), heading, n_out)
    R = Slerp(ta, Rotation.from_quat(_unit_xyzw(ca["q"])))(t)
    return Ekf2Estimate(name, t, c["p"], c["v"], R.as_quat(), R.inv().apply(c["v"]), heading, n_out)


_AID_FIELDS = ("observation", "observation_variance", "innovation", "innovation_variance", "test_ratio")


def _aid_source(d, t0_us: int, issues: list[str]) -> AidSource:
    if "innovation" in d.data:
        dof = 1
    else:
        dof = 0
        while f"innovation[{dof}]" in d.data:
            dof += 1
        if dof == 0:
            raise _Layout(f"no field 'innovation' (fields: {', '.join(list(d.data)[:12])}...)")
    cols = {k: (_col(d, k)[:, None] if dof == 1 else _vec(d, k, dof)) for k in _AID_FIELDS}
    for flag in ("fused", "innovation_rejected"):
        if flag in d.data:
            cols[flag] = _col(d, flag) != 0
        elif f"{flag}[0]" in d.data:  # per-axis flags (older message definitions)
            axes = _vec(d, flag, dof) != 0
            cols[flag] = axes.all(axis=1) if flag == "fused" else axes.any(axis=1)
        else:
            raise _Layout(f"no field {flag!r}")
    t, c = _clean(d.name, _times_s(d, t0_us), cols, issues, finite=(), dedup=False)
    return AidSource(d.name, t, *(c[k] for k in _AID_FIELDS), c["fused"], c["innovation_rejected"])


# --------------------------------------------------------------------------------------------
# Consistency of one aid source
# --------------------------------------------------------------------------------------------
def aid_source_summary(src: AidSource) -> dict:
    """Counts and NIS of one ekf2 aid source against chi-square.

    Counts: ``samples`` (rows logged), ``fused``, ``rejected`` (``innovation_rejected``). Over the
    fused rows whose innovation and innovation variance are finite and the variance positive
    (``nis_n`` of them; ``nis_excluded`` fused rows are not), the per-axis NIS
    ``innovation^2 / innovation_variance`` and its mean per axis (``nis_mean_axes``, each against
    chi-square(1): ``nis_axis_mean_band_95``), and the mean of their sum (``nis_sum_mean``)
    against chi-square(dof) (``nis_sum_mean_band_95``, the 95 % band of a mean of ``nis_n``
    samples, `uavsar.consistency.nis_mean_band`).

    ekf2 logs the *prior* innovation variance ``H P H^T + R`` of each axis and no cross terms
    between axes (a 2-D or 3-D source is fused as sequential scalar updates), so the summed NIS is
    only approximately chi-square(dof) (``docs/px4.md``, "Logged"). Fused rows passed ekf2's gate
    (``test_ratio <= 1``, per axis ``NIS <= gate^2``), so the fused NIS is cut off at ``gate^2``
    per axis; at ekf2's gates of 3-5 sigma that removes under 0.3 % of a consistent source's
    samples.
    """
    fused = src.fused
    innov = src.innovation[fused]
    var = src.innovation_variance[fused]
    ok = np.isfinite(innov).all(axis=1) & np.isfinite(var).all(axis=1) & (var > 0).all(axis=1)
    n = int(ok.sum())
    nis = innov[ok] ** 2 / var[ok]
    out: dict = {
        "topic": src.topic, "dof": src.dof,
        "samples": len(src.t_s), "fused": int(fused.sum()), "rejected": int(src.innovation_rejected.sum()),
        "nis_n": n, "nis_excluded": int(fused.sum()) - n,
        "nis_mean_axes": [float(x) for x in nis.mean(axis=0)] if n else [],
        "nis_sum_mean": float(nis.sum(axis=1).mean()) if n else float("nan"),
        "nis_axis_mean_band_95": list(nis_mean_band(n, 1)) if n else [],
        "nis_sum_mean_band_95": list(nis_mean_band(n, src.dof)) if n else [],
    }
    return out
