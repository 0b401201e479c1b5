"""Replay a field log through PX4 SITL's ekf2 (``replay(FIELD_LOG, ekf="px4")``).

A field log (ROS 1 ``.bag``, ROS 2 folder, MCAP with a field map: :mod:`harness.logs.fieldlog`)
has an IMU, radar scans, maybe a barometer and the radar's trigger stamps, and no truth, no
magnetometer, no GNSS, no down range. What PX4 is given, in lockstep (one ``HIL_SENSOR``, then
PX4's ``HIL_ACTUATOR_CONTROLS``), and what it is not:

* **IMU**: every logged sample, one lockstep step each, at its own stamp (body FRD, nothing
  resampled). PX4's sensor pipeline needs a steady rate, so the step clock is the IMU's header
  stamps where they are steady (a driver's sensor clock), else the log's record time, and a log
  whose IMU is on neither (:func:`imu_interval_problem`: slower than :data:`IMU_RATE_MIN_HZ`,
  bursty, or with a gap over :data:`IMU_GAP_MAX_S`) is refused (:func:`imu_step_clock`). Header
  stamps are mapped into log time by the smallest record-minus-stamp offset of the IMU, so every
  step lies at or before its own record time; the trigger and barometer stamps, when on that same
  clock, go through the same map (:func:`on_imu_clock`).
* **barometer** (when the log has one): each sample in the ``HIL_SENSOR`` of the first step at or
  after its stamp, pressure in hPa; ``EKF2_HGT_REF`` 0. The temperature is not in
  ``sensor_msgs/FluidPressure``: a constant :data:`BARO_TEMPERATURE_DEGC` is sent (PX4 uses it for
  air density, not for the baro height) and listed as synthesised. Without a barometer nothing is
  sent and ``EKF2_BARO_CTRL`` 0 (:func:`field_px4_params`).
* **radar**: each scan's velocity as re-estimated by our solver (the embedded replay's, the same
  numbers both EKFs get), with the embedded EKF's measurement noise
  (:func:`harness.autopilots.embedded.ekf.radar_velocity_noise_m2_s2`), as external-vision
  ``ODOMETRY`` in BODY_FRD (:func:`harness.autopilots.px4.bridge.ev_velocity_odometry_msg`). PX4's
  simulator link stamps ODOMETRY with its receipt time, so every scan goes at the first step at or
  after ``t_valid + D``: ``t_valid`` its trigger plus half its exposure
  (:func:`harness.replay.inputs.scan_validity_times`, the lag the embedded replay calibrated), ``D``
  the largest age at which a scan of the log became available (its arrival in the bag), so no scan
  is sent before it existed and all are equally old; ``EKF2_EV_DELAY`` is their mean age at send
  less ekf2's own half filter period. Invalid scans are not sent (counted).
* **no magnetometer, no GNSS, no range, no truth**: the mag-less parameter set of docs/px4.md
  ("Without GPS and magnetometer"); no ``HIL_STATE_QUATERNION`` (``HilBridge(send_truth=False)``).
* **pre-roll**: ekf2 aligns its tilt on a still IMU. The log's first ``ReplayConfig.align_s`` (it
  must be still: :func:`harness.replay.inputs.imu_noise_from_still`) is played over and over,
  IMU and barometer, at the IMU's median step, for ``Px4ReplayConfig.field_preroll_s`` of PX4
  time from the lockstep's first step (longer, and said so, only if MAVSDK has not yet heard
  ekf2's ODOMETRY); then the log itself. The result's ``synthesised`` list names it, and
  everything else ekf2 saw that the log does not hold. The pre-roll's length is PX4 time, not
  wall time; what still depends on the host is where in it PX4's boot (rcS) starts ekf2 and when
  lockstep begins (PX4 free-runs before its first answer): two runs on the demo bag differed by
  0.005 in NIS mean and 0.0003 m/s in RMS.

ekf2 runs **disarmed** (nothing flies): its land detector says "landed" throughout. What that
changes for this set-up, read in v1.15.3 (``src/modules/ekf2/EKF/``): EV velocity fusion itself is
the same on the ground (``ev_vel_control.cpp``: gate, quality, start); only the count of the
"fusion failing" velocity resets is not spent on the ground (unlimited; the replay counts every
reset from the ULog); zero-velocity updates stop while EV velocity aids vertically
(``aid_sources/ZeroVelocityUpdate.cpp``); gravity and fake-position fusion stop with any horizontal
aiding (``gravity_fusion.cpp``, ``fake_pos_control.cpp``); the zero-gyro update
(``aid_sources/ZeroGyroUpdate.cpp``) runs while the land detector says "at rest", which it judges
from the IMU's vibration (``land_detector/LandDetector.cpp``), so it is measured
(``px4.land_detector``: at-rest time inside the moving part) rather than assumed.

Outputs, in log time (``t_log = t_px4 - px4.time_offset_s``): ekf2's ODOMETRY (``ekf``), its EV
fusion from the ULog (``estimator_aid_src_ev_vel``: fused, rejected, NIS; resets from
``estimator_event_flags``), the consistency figures against the radar in body axes (ekf2 has no
heading without a magnetometer, so nothing is compared in NED), and the embedded EKF beside it.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.replay.inputs import ReplayError, ReplayInputs, imu_noise_from_still, scan_validity_times
from harness.replay.px4 import Px4ReplayConfig, Px4ReplayError, replay_run_dir, run_lockstep_session

log = logging.getLogger(__name__)

__all__ = [
    "EvSend",
    "FieldSchedule",
    "ImuClock",
    "Px4Param",
    "build_field_schedule",
    "ekf2_ev_fusion",
    "field_px4_params",
    "imu_interval_problem",
    "imu_step_clock",
    "land_detector_summary",
    "match_nearest",
    "on_imu_clock",
    "read_ekf2_ulog",
    "replay_field_px4",
    "reset_times",
    "synthesised_signals",
]

IMU_RATE_MIN_HZ = 100.0
"""Slowest IMU replayed: ekf2 runs its filter every ``EKF2_PREDICT_US`` (10 ms) on the IMU samples
that arrived since; a slower IMU leaves it without a sample for some filter steps."""
IMU_STEP_MIN_FRACTION = 0.5
"""No IMU step may be shorter than this fraction of the median step: shorter ones are a driver's
bursts (the demo bag's record times: 3 us after a 43 ms wait), not the sensor's sampling, and PX4's
IMU pipeline (``sensors/vehicle_imu``) estimates the rate from the steps."""
IMU_GAP_MAX_S = 0.020
"""Longest IMU step (a dropped sample or two): ekf2 bounds its filter step to twice
``EKF2_PREDICT_US`` (``ekf.cpp``, ``_dt_ekf_avg``), so a longer gap is integrated as a step it does
not expect."""
IMU_GAP_FACTOR = 1.5
"""A step this many times the median or longer counts as a gap (dropped samples; counted)."""
SHARED_CLOCK_LATENCY_MAX_S = 0.05
"""A trigger or barometer's header stamps are taken to be on the IMU's clock when their median
record-minus-stamp offset, after the IMU's map, is within this of zero (a bag's transport
latency: the demo bag's are 1.1-1.4 ms); otherwise their record times are used."""
BARO_PA_RANGE = (30e3, 110e3)
"""Pressures a barometer reading may have [Pa] (ISA 9 km to 700 m below sea level):
sensor_msgs/FluidPressure is in pascals, and a driver that writes hPa (about 1000) is refused
rather than read as a climb to orbit."""
BARO_TEMPERATURE_DEGC = 20.0
"""The temperature sent with each baro sample (FluidPressure has none; synthesised, listed)."""
EV_DELAY_MAX_S = 0.300
"""``EKF2_EV_DELAY``'s maximum (ekf2's module.yaml)."""
EKF2_PREDICT_S = 0.010
"""``EKF2_PREDICT_US``: ekf2 moves an EV sample back by half of it itself (``setExtVisionData``)."""
EV_MATCH_S = 0.025
"""An ekf2 EV row belongs to the scan whose validity time is within this of its sample time
(a quarter of the 10 Hz scan period; ekf2's own placement is within a filter step of it)."""
MAX_ULOG_BYTES = 512 * 2**20
"""Largest ULog read (a replay of a minute writes about 30 MB)."""


class Px4Param(tuple):
    """``(name, value, why)``: one PX4 parameter of :func:`field_px4_params`."""

    __slots__ = ()

    def __new__(cls, name: str, value: float, why: str):
        return super().__new__(cls, (name, value, why))

    @property
    def name(self) -> str:
        return self[0]

    @property
    def value(self) -> float:
        return self[1]

    @property
    def why(self) -> str:
        return self[2]


# ----------------------------------------------------------------------------- clocks
def imu_interval_problem(t_s: np.ndarray) -> str | None:
    """Why IMU stamps ``t_s`` (K,) [s] cannot be PX4's lockstep steps, or None when they can
    (see :data:`IMU_RATE_MIN_HZ`, :data:`IMU_STEP_MIN_FRACTION`, :data:`IMU_GAP_MAX_S`)."""
    t = np.asarray(t_s, float).reshape(-1)
    if t.size < 3:
        return f"{t.size} samples"
    if not np.all(np.isfinite(t)):
        return f"stamp not finite at sample {int(np.argmin(np.isfinite(t)))}"
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        return f"stamps not increasing at sample {k + 1} (step {dt[k] * 1e3:.3f} ms)"
    mean = float((t[-1] - t[0]) / (t.size - 1))  # not the median: in bursts most steps are tiny
    if 1.0 / mean < IMU_RATE_MIN_HZ:
        return f"rate {1.0 / mean:.1f} Hz, below the {IMU_RATE_MIN_HZ:.0f} Hz ekf2 filters at"
    k = int(np.argmin(dt))
    if dt[k] < IMU_STEP_MIN_FRACTION * mean:
        return (f"bursty: a step of {dt[k] * 1e3:.3f} ms at sample {k + 1} against the mean "
                f"{mean * 1e3:.3f} ms")
    k = int(np.argmax(dt))
    if dt[k] > IMU_GAP_MAX_S:
        return f"a gap of {dt[k] * 1e3:.1f} ms at sample {k + 1} (at most {IMU_GAP_MAX_S * 1e3:.0f} ms)"
    return None


@dataclass(frozen=True)
class ImuClock:
    """The IMU's lockstep steps: ``t_s`` (K,) log time of each step, ``order`` (K,) the log's
    sample each step plays, ``source`` ``"header"`` (its stamps, mapped by ``t = stamp +
    offset_s``) or ``"record"`` (the log's own times, ``offset_s`` 0), the rate and the step
    statistics, ``gaps`` (steps of :data:`IMU_GAP_FACTOR` x the median or more) and why the
    other clock was not used (``other``)."""

    t_s: np.ndarray
    order: np.ndarray
    source: str
    offset_s: float
    rate_hz: float
    dt_median_s: float
    dt_min_s: float
    dt_max_s: float
    dt_std_s: float
    gaps: int
    other: str

    def summary(self) -> dict:
        return {"source": self.source, "offset_s": self.offset_s, "rate_hz": self.rate_hz,
                "dt_median_ms": 1e3 * self.dt_median_s, "dt_min_ms": 1e3 * self.dt_min_s,
                "dt_max_ms": 1e3 * self.dt_max_s, "dt_std_ms": 1e3 * self.dt_std_s, "gaps": self.gaps,
                "other_clock": self.other, "n": int(self.t_s.size)}


def _clock(t: np.ndarray, order: np.ndarray, source: str, offset: float, other: str) -> ImuClock:
    dt = np.diff(t)
    med = float(np.median(dt))
    return ImuClock(t, order, source, offset, 1.0 / med, med, float(dt.min()), float(dt.max()), float(dt.std()),
                    int(np.sum(dt >= IMU_GAP_FACTOR * med)), other)


def imu_step_clock(t_log_s: np.ndarray, stamp_s: np.ndarray | None, name: str = "log") -> ImuClock:
    """The clock PX4's lockstep runs on: the IMU's header stamps ``stamp_s`` (absolute) when
    they are set and steady, else its log times ``t_log_s`` when those are.

    Raises
    ------
    ReplayError
        Neither is usable (:func:`imu_interval_problem` says why, for both).
    """
    t_log = np.asarray(t_log_s, float).reshape(-1)
    why: dict[str, str] = {}
    if stamp_s is not None and np.asarray(stamp_s).size == t_log.size and np.all(np.asarray(stamp_s) > 0):
        st = np.asarray(stamp_s, float)
        order = np.argsort(st, kind="stable")
        offset = float(np.min(t_log - st))
        t = st[order] + offset
        problem = imu_interval_problem(t)
        if problem is None:
            return _clock(t, order, "header", offset, f"record time: {imu_interval_problem(t_log) or 'usable'}")
        why["header stamps"] = problem
    else:
        why["header stamps"] = "not set (zero)"
    problem = imu_interval_problem(t_log)
    if problem is None:
        return _clock(t_log, np.arange(t_log.size), "record", 0.0, f"header stamps: {why['header stamps']}")
    why["record time"] = problem
    raise ReplayError(f"{name}: the IMU cannot drive PX4's lockstep (one HIL_SENSOR per sample needs a steady rate): "
                      + "; ".join(f"{k}: {v}" for k, v in why.items()))


def on_imu_clock(clock: ImuClock, t_log_s: np.ndarray, stamp_s: np.ndarray | None, what: str) -> tuple[np.ndarray, str]:
    """Times of another stream of the log (trigger, barometer) on the IMU's step clock: its header
    stamps through the IMU's map when the IMU runs on header stamps and they share its clock
    (:data:`SHARED_CLOCK_LATENCY_MAX_S`), else its log times. Returns ``(t_s, how)``."""
    t_log = np.asarray(t_log_s, float).reshape(-1)
    if clock.source != "header":
        return t_log, f"{what}: log time (as the IMU)"
    if stamp_s is None or np.asarray(stamp_s).size != t_log.size or not np.all(np.asarray(stamp_s) > 0):
        return t_log, f"{what}: log time (no header stamps)"
    t = np.asarray(stamp_s, float) + clock.offset_s
    lat = float(np.median(t_log - t)) if t.size else 0.0
    if abs(lat) <= SHARED_CLOCK_LATENCY_MAX_S:
        return t, f"{what}: header stamps on the IMU's clock (median record latency {lat * 1e3:.1f} ms)"
    return t_log, f"{what}: log time (its header stamps are {lat:.3f} s off the IMU's clock)"


# ----------------------------------------------------------------------------- the schedule
@dataclass(frozen=True)
class EvSend:
    """One radar scan sent as EV velocity: ``scan`` its index, ``k`` the IMU step it goes with,
    ``t_valid_s`` (log time, IMU clock), ``age_s`` at send (step time less ``t_valid_s``),
    ``v_R_m_s`` (3,) and ``covariance`` (3, 3) [m^2/s^2] in the radar frame (the embedded EKF's
    measurement noise), ``quality`` 0..1."""

    scan: int
    k: int
    t_valid_s: float
    age_s: float
    v_R_m_s: np.ndarray
    covariance: np.ndarray
    quality: float
    valid: bool = True


@dataclass(frozen=True)
class FieldSchedule:
    """What the lockstep sends, step by step (see the module docstring).

    ``clock``: the IMU's steps; ``accel_B_m_s2`` / ``gyro_B_rad_s`` (K, 3) in step order;
    ``baro_k`` / ``baro_Pa`` (M,): the step each baro sample goes with and its pressure;
    ``ev``: the EV sends in step order; ``ev_hold_s`` the common age ``D`` they are held to;
    ``preroll_k``: the steps of the still start the pre-roll plays round; ``notes``: how each
    stream's times were taken; ``not_sent``: counts of what was left out and why.
    """

    clock: ImuClock
    accel_B_m_s2: np.ndarray
    gyro_B_rad_s: np.ndarray
    baro_k: np.ndarray
    baro_Pa: np.ndarray
    baro_age_s: float
    ev: tuple[EvSend, ...]
    ev_hold_s: float
    scan_valid_t_s: np.ndarray
    preroll_k: np.ndarray
    notes: tuple[str, ...]
    not_sent: dict

    @property
    def t_s(self) -> np.ndarray:
        return self.clock.t_s

    @property
    def has_baro(self) -> bool:
        return self.baro_k.size > 0

    @property
    def ev_age_mean_s(self) -> float:
        return float(np.mean([e.age_s for e in self.ev])) if self.ev else float("nan")

    def ev_timing(self) -> dict:
        ages = np.array([e.age_s for e in self.ev], float)
        return {"hold_ms": 1e3 * self.ev_hold_s, "n_sent": len(self.ev),
                "age_at_send_ms": {"mean": 1e3 * float(ages.mean()), "min": 1e3 * float(ages.min()),
                                   "max": 1e3 * float(ages.max())} if ages.size else {}}


def build_field_schedule(inp: ReplayInputs, scans: dict, noise_m_s: float, noise_rel: float,
                         align_s: float = 1.0, name: str = "log") -> FieldSchedule:
    """The lockstep schedule of field log ``inp`` (read with its ``field_run``).

    ``scans``: the embedded replay's ``velocity`` timeline (``valid``, ``v_R_radar_m_s``,
    ``cov_R_radar_m2_s2``, ``quality`` per scan), so ekf2 gets the same velocities; ``noise_m_s``,
    ``noise_rel``: the embedded EKF's radar noise terms, added to each scan's covariance
    (:func:`harness.autopilots.embedded.ekf.radar_velocity_noise_m2_s2`); ``align_s``: the still
    start the pre-roll repeats.

    Raises
    ------
    ReplayError
        No field run, an IMU that cannot be stepped (:func:`imu_step_clock`), a start that is not
        still, a barometer reading outside :data:`BARO_PA_RANGE`, or scans older than ekf2's
        largest ``EKF2_EV_DELAY`` when they arrive.
    """
    from harness.autopilots.embedded.ekf import radar_velocity_noise_m2_s2

    run = inp.field_run
    if run is None:
        raise ReplayError(f"{name}: not a field log (the PX4 replay of our own logs is harness.replay.px4)")
    clock = imu_step_clock(run.imu_t_s, run.log.imu.stamp_s, name)
    t = clock.t_s
    accel = np.asarray(run.accel_B_m_s2, float)[clock.order]
    gyro = np.asarray(run.gyro_B_rad_s, float)[clock.order]
    if not (np.all(np.isfinite(accel)) and np.all(np.isfinite(gyro))):
        k = int(np.argmin(np.isfinite(accel).all(axis=1) & np.isfinite(gyro).all(axis=1)))
        raise ReplayError(f"{name}: IMU sample {k} (t = {t[k]:.3f} s) is not finite: nothing can be sent to PX4 for it")
    notes = [(f"IMU: {clock.source} stamps, {clock.rate_hz:.1f} Hz, steps {1e3 * clock.dt_min_s:.3f}-"
              f"{1e3 * clock.dt_max_s:.3f} ms, {clock.gaps} gaps ({clock.other})")]
    not_sent: dict = {}

    still = imu_noise_from_still(t, gyro, accel, align_s)
    if not still.still:
        raise ReplayError(f"{name}: the first {align_s:g} s of the IMU is not still (gyro rms up to "
                          f"{max(still.gyro_std_rad_s):.3f} rad/s, accel rms up to {max(still.accel_std_m_s2):.3f} m/s^2): "
                          "ekf2 aligns its tilt on a still IMU in the pre-roll, which repeats that second")
    preroll_k = np.flatnonzero(t <= t[0] + align_s)

    baro_k = np.zeros(0, int)
    baro_p = np.zeros(0)
    baro_age = float("nan")
    b = run.log.baro
    notes.append(f"barometer: {run.log.baro_note or 'none'}")
    if b is not None and b.t_s.size:
        tb, how = on_imu_clock(clock, b.t_s, b.stamp_s, "barometer")
        notes.append(how)
        p = np.asarray(b.pressure_Pa, float)
        fin = np.isfinite(p) & np.isfinite(tb)
        if (~fin).any():
            not_sent["baro_not_finite"] = int((~fin).sum())
        bad = fin & ((p < BARO_PA_RANGE[0]) | (p > BARO_PA_RANGE[1]))
        if bad.any():
            j = int(np.argmax(bad))
            raise ReplayError(f"{name}: {b.topic} sample {j} reads {p[j]:g}, outside {BARO_PA_RANGE[0]:g}-"
                              f"{BARO_PA_RANGE[1]:g} Pa (sensor_msgs/FluidPressure is in pascals)")
        k = np.searchsorted(t, tb[fin], side="left")
        inside = k < t.size
        if (~inside).any():
            not_sent["baro_after_imu"] = int((~inside).sum())
        baro_k, baro_p = k[inside], p[fin][inside]
        # two samples on one step (a baro faster than the IMU): the later one is sent
        last = np.r_[baro_k[1:] != baro_k[:-1], True] if baro_k.size else np.zeros(0, bool)
        if (~last).any():
            not_sent["baro_same_step"] = int((~last).sum())
        ages = t[baro_k] - tb[fin][inside]
        baro_k, baro_p, ages = baro_k[last], baro_p[last], ages[last]
        baro_age = float(np.mean(ages)) if ages.size else float("nan")

    n_scan = inp.scan_t_s.size
    valid = np.asarray(scans["valid"], bool).reshape(-1)
    if valid.size != n_scan:
        raise ReplayError(f"{name}: {valid.size} scan estimates for {n_scan} scans")
    v_R = np.asarray(scans["v_R_radar_m_s"], float).reshape(-1, 3)
    cov = np.asarray(scans["cov_R_radar_m2_s2"], float).reshape(-1, 3, 3)
    qual = np.asarray(scans["quality"], float).reshape(-1)
    trig = run.log.trigger_t_s
    if trig is not None and np.asarray(trig).size:
        tt, how = on_imu_clock(clock, trig, run.log.trigger_stamp_s, "radar trigger")
        lag = inp.trigger_lag if inp.trigger_lag is not None else 0
        t_valid = scan_validity_times(inp.scan_t_s, np.sort(tt), inp.radar_frame_s, inp.radar_rate_hz, lag)
        notes.append(f"{how}; scan valid at trigger - {lag} + half its exposure")
    else:
        t_valid = np.asarray(inp.scan_t_s, float).copy()
        notes.append("radar: no trigger; a scan is valid at its arrival")
    age_needed = np.asarray(inp.scan_t_s, float) - t_valid
    use = valid & np.isfinite(t_valid) & np.all(np.isfinite(v_R), axis=1) & np.all(np.isfinite(cov.reshape(-1, 9)), axis=1)
    not_sent["scan_invalid"] = int((~valid).sum())
    if (valid & ~use).any():
        not_sent["scan_not_finite"] = int((valid & ~use).sum())
    inside = use & (t_valid >= t[0]) & (t_valid <= t[-1])
    not_sent["scan_outside_imu"] = int((use & ~inside).sum())
    hold = float(max(0.0, np.max(age_needed[inside]))) if inside.any() else 0.0
    if hold + IMU_GAP_MAX_S - 0.5 * EKF2_PREDICT_S > EV_DELAY_MAX_S:
        raise ReplayError(f"{name}: radar scans arrive up to {hold * 1e3:.0f} ms after they were measured; ekf2's "
                          f"EKF2_EV_DELAY goes to {EV_DELAY_MAX_S * 1e3:.0f} ms")
    ev: dict[int, EvSend] = {}
    for s in np.flatnonzero(inside):
        k = int(np.searchsorted(t, t_valid[s] + hold - 1e-9, side="left"))
        if k >= t.size:
            not_sent["scan_after_imu"] = not_sent.get("scan_after_imu", 0) + 1
            continue
        if k in ev:  # two scans on one IMU step (closer than a step): the later one goes
            not_sent["scan_same_step"] = not_sent.get("scan_same_step", 0) + 1
        C = radar_velocity_noise_m2_s2(cov[s], v_R[s], noise_m_s, noise_rel)
        ev[k] = EvSend(int(s), k, float(t_valid[s]), float(t[k] - t_valid[s]), v_R[s].copy(), C,
                       float(qual[s]) if math.isfinite(qual[s]) else 0.0)
    return FieldSchedule(clock, accel, gyro, baro_k.astype(int), baro_p, baro_age, tuple(ev[k] for k in sorted(ev)), hold,
                         t_valid, preroll_k, tuple(notes), not_sent)


# ----------------------------------------------------------------------------- parameters
def field_px4_params(*, has_baro: bool, has_range: bool, p_BR_B_m, ev_age_s: float,
                     baro_age_s: float = float("nan"), gyro_noise_rad_s_rt_hz: float | None = None,
                     accel_noise_m_s2_rt_hz: float | None = None) -> tuple[Px4Param, ...]:
    r"""PX4 parameters for a field log's replay on top of the version's parameter file, each with
    why (docs/px4.md, "Without GPS and magnetometer" and "External-vision velocity").

    ``has_baro``: the log's barometer is sent (height reference) or not; ``has_range``: a down
    range is sent as DISTANCE_SENSOR (the flights' set-up; field logs read today carry none);
    ``p_BR_B_m``: the radar's origin in body FRD; ``ev_age_s``: the scans' mean age when PX4
    receives them; ``baro_age_s``: the baro samples' mean age at send; ``gyro_noise_rad_s_rt_hz``,
    ``accel_noise_m_s2_rt_hz``: the IMU's white-noise densities the embedded EKF uses (None:
    ekf2's defaults). ekf2 takes them per filter step, as a rate's standard deviation over
    ``EKF2_PREDICT_US`` (its velocity variance grows by ``EKF2_ACC_NOISE^2 dt^2`` a step,
    ``covariance.cpp``), so a density ``N`` is

    .. math:: \mathrm{EKF2\_ACC\_NOISE} = N / \sqrt{dt}, \quad dt = \mathrm{EKF2\_PREDICT\_US}.
    """
    from harness.autopilots.px4.session import ev_velocity_param_set

    out = [Px4Param("SYS_HAS_MAG", 0, "no magnetometer in the log: commander does not require one"),
           Px4Param("EKF2_MAG_TYPE", 5, "None: ekf2 fuses no magnetometer (mag_control.cpp); no heading source, "
                                        "so the heading stays at its gravity-only start and velocity is compared in body axes"),
           Px4Param("SYS_HAS_GPS", 0, "no GNSS in the log"),
           Px4Param("EKF2_GPS_CTRL", 0, "no GNSS in the log"),
           Px4Param("EKF2_IMU_POS_X", 0.0, "the body frame of a field rig is its IMU's"),
           Px4Param("EKF2_IMU_POS_Y", 0.0, "the body frame of a field rig is its IMU's"),
           Px4Param("EKF2_IMU_POS_Z", 0.0, "the body frame of a field rig is its IMU's")]
    why_ev = {"EKF2_EV_CTRL": "3-D velocity only (bit 2): the radar has no position or yaw",
              "EKF2_EV_NOISE_MD": "use the variance each ODOMETRY carries",
              "EKF2_EVV_NOISE": "0.01 m/s, its minimum: the sent covariance (solver + the embedded EKF's noise terms) governs",
              "EKF2_EVV_GATE": "5 sigma per axis, as the flights",
              "EKF2_EV_QMIN": "quality >= 1: every valid scan (invalid ones are not sent)",
              "EKF2_EV_POS_X": "radar origin in body FRD (field map l_b_r_*): ekf2 removes omega x l",
              "EKF2_EV_POS_Y": "radar origin in body FRD (field map l_b_r_*)",
              "EKF2_EV_POS_Z": "radar origin in body FRD (field map l_b_r_*)",
              "EKF2_EV_DELAY": f"the scans' mean age at receipt {ev_age_s * 1e3:.1f} ms less ekf2's half filter period",
              "EKF2_OF_CTRL": "the radar goes as EV velocity, not as flow (never fused twice)"}
    out += [Px4Param(n, v, why_ev.get(n, "")) for n, v in ev_velocity_param_set(p_BR_B_m, ev_age_s)]
    rt = math.sqrt(EKF2_PREDICT_S)
    for name, density, unit, lo, hi in (("EKF2_GYR_NOISE", gyro_noise_rad_s_rt_hz, "rad/s", 1e-4, 0.1),
                                        ("EKF2_ACC_NOISE", accel_noise_m_s2_rt_hz, "m/s^2", 0.01, 1.0)):
        if density is not None and math.isfinite(density) and density > 0:
            v = min(max(density / rt, lo), hi)
            out.append(Px4Param(name, round(v, 5), f"the embedded EKF's IMU noise ({density:.3g} {unit}/sqrt(Hz): the still "
                                                    f"second's, floored) per {EKF2_PREDICT_S * 1e3:.0f} ms filter step"))
    if has_range:
        out += [Px4Param("EKF2_RNG_CTRL", 2, "the down range is fused (as the flights)"),
                Px4Param("EKF2_HGT_REF", 2, "height above the floor from the range, as the flights")]
    else:
        out.append(Px4Param("EKF2_RNG_CTRL", 0, "no down range in the log"))
    if has_baro:
        out += [Px4Param("SYS_HAS_BARO", 1, "the log's barometer is sent"),
                Px4Param("EKF2_BARO_CTRL", 1, "fuse the log's barometer")]
        if not has_range:
            out.append(Px4Param("EKF2_HGT_REF", 0, "height reference: the log's barometer"))
        d = baro_age_s if math.isfinite(baro_age_s) else 0.0
        out.append(Px4Param("EKF2_BARO_DELAY", round(1e3 * d, 1),
                            "each sample goes with the first IMU step at or after its stamp: its mean age then"))
    else:
        out += [Px4Param("SYS_HAS_BARO", 0, "no barometer in the log"),
                Px4Param("EKF2_BARO_CTRL", 0, "no barometer in the log: nothing is sent, nothing synthesised")]
        if not has_range:
            out.append(Px4Param("EKF2_HGT_REF", 3, "no height sensor: vision is the one source that aids height, through "
                                                   "its vertical velocity; with no EV height fused (EKF2_EV_CTRL 4) ekf2 "
                                                   "finds no reference (checkHeightSensorRefFallback) and its height is "
                                                   "the integral of the fused vertical velocity, unreferenced"))
    return tuple(out)


# ----------------------------------------------------------------------------- lockstep
@dataclass(frozen=True)
class _Clock:
    t_s: float


@dataclass(frozen=True)
class _Imu:
    accel_B_m_s2: np.ndarray
    gyro_B_rad_s: np.ndarray


@dataclass(frozen=True)
class _Baro:
    pressure_Pa: float
    pressure_altitude_m: float
    temperature_degC: float = BARO_TEMPERATURE_DEGC


@dataclass(frozen=True)
class _Radar:
    velocity: EvSend
    range: object
    flow: object = None


@dataclass(frozen=True)
class _Step:
    state: _Clock
    imu: _Imu
    baro: _Baro | None = None
    mag: None = None
    radar: _Radar | None = None


def _no_range(t_s: float):
    """A range with no limits: the bridge sends no DISTANCE_SENSOR for it (a field log has none)."""
    from uavsar.measurements import RangeMeasurement

    nan = float("nan")
    return RangeMeasurement(t_s, nan, nan, nan, 0, False, "field log: no down range")


class _FieldLockstep(threading.Thread):
    """Pre-roll (the still start, round and round), then the log, one HIL_SENSOR per IMU sample."""

    def __init__(self, sched: FieldSchedule, bridge, cfg: Px4ReplayConfig) -> None:
        super().__init__(name="px4-field-lockstep", daemon=True)
        from harness.world.sensors import isa_altitude_m

        self.s, self.bridge, self.cfg = sched, bridge, cfg
        self.baro_at = {int(k): _Baro(float(p), float(isa_altitude_m(p))) for k, p in zip(sched.baro_k, sched.baro_Pa)}
        self.ev_at = {e.k: e for e in sched.ev}
        self.odometry_ready = threading.Event()
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.t_s = 0.0
        self.offset_s = math.nan
        self.preroll_steps = 0
        self.preroll_extended_steps = 0
        self.preroll_s = 0.0
        self.wall_s = 0.0
        self.done = False

    def _exchange(self, t_px4: float, k: int, radar: _Radar | None) -> None:
        s = self.s
        self.bridge.send_step(_Step(_Clock(t_px4), _Imu(s.accel_B_m_s2[k], s.gyro_B_rad_s[k]), self.baro_at.get(k),
                                    None, radar))
        self.bridge.receive_actuators()
        self.t_s = t_px4

    def run(self) -> None:
        s = self.s
        dt = s.clock.dt_median_s
        t0 = time.monotonic()
        try:
            t_px4 = dt
            deadline = t0 + self.cfg.preroll_wall_timeout_s
            n = s.preroll_k.size
            while not self.stop_event.is_set():
                t_lock = self.bridge.stats.lockstep_since_usec
                if t_lock is not None and t_px4 >= t_lock * 1e-6 + self.cfg.field_preroll_s:
                    if self.odometry_ready.is_set():
                        break
                    self.preroll_extended_steps += 1
                if time.monotonic() > deadline:
                    raise Px4ReplayError(f"pre-roll: no ODOMETRY from PX4 within {self.cfg.preroll_wall_timeout_s:.0f} s "
                                         f"of wall time (lockstep {'running' if self.bridge.lockstep else 'never started'})")
                self._exchange(t_px4, int(s.preroll_k[self.preroll_steps % n]), None)
                self.preroll_steps += 1
                t_px4 += dt
            self.preroll_s = t_px4 - dt
            self.offset_s = t_px4 - float(s.t_s[0])
            for k in range(s.t_s.size):
                if self.stop_event.is_set():
                    return
                ev = self.ev_at.get(k)
                t_k = float(s.t_s[k]) + self.offset_s
                self._exchange(t_k, k, None if ev is None else _Radar(ev, _no_range(t_k)))
            self.done = True
        except BaseException as e:  # noqa: BLE001 - handed to the asyncio side
            self.error = e
        finally:
            self.wall_s = time.monotonic() - t0


# ----------------------------------------------------------------------------- the ULog
ULOG_TOPICS = ("estimator_aid_src_ev_vel", "estimator_event_flags", "estimator_status_flags", "vehicle_attitude",
               "vehicle_land_detected", "estimator_sensor_bias")
"""What :func:`read_ekf2_ulog` keeps of a PX4 ULog."""


def read_ekf2_ulog(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """ekf2's topics of a PX4 ULog (:data:`ULOG_TOPICS`, instance 0), each a dict of field arrays
    as pyulog names them (``innovation[0]`` ...); a topic the log lacks is absent. Read by the
    project's one bounded ULog reader (`harness.logs.ulog.read_ulog_topics`).

    Raises
    ------
    ReplayError
        No such file, one over :data:`MAX_ULOG_BYTES`, or one the reader refuses.
    """
    from harness.logs.ulog import UlogError, read_ulog_topics

    try:
        return read_ulog_topics(path, ULOG_TOPICS, max_bytes=MAX_ULOG_BYTES)
    except UlogError as e:
        raise ReplayError(str(e)) from None


def _vec(d: dict, name: str, n: int = 3) -> np.ndarray:
    return np.column_stack([np.asarray(d[f"{name}[{i}]"], float) for i in range(n)])


def _attitude_at(ul: dict, t_px4_s: np.ndarray, odo: np.ndarray):
    """ekf2's attitude (scipy Rotation) at PX4 times: ``vehicle_attitude`` from the ULog, else the
    recorded ODOMETRY's quaternions (``odo`` rows t, p, v, q_xyzw)."""
    from scipy.spatial.transform import Rotation, Slerp

    att = ul.get("vehicle_attitude")
    if att is not None and att["timestamp"].size > 1:
        ts = np.asarray(att.get("timestamp_sample", att["timestamp"]), float) * 1e-6
        q_wxyz = _vec(att, "q", 4)
        order = np.argsort(ts, kind="stable")
        ts, q_wxyz = ts[order], q_wxyz[order]
        keep = np.r_[True, np.diff(ts) > 0]
        ts, q = ts[keep], q_wxyz[keep][:, [1, 2, 3, 0]]
    else:
        ts, q = odo[:, 0], odo[:, 7:11]
    return Slerp(ts, Rotation.from_quat(q))(np.clip(t_px4_s, ts[0], ts[-1]))


def ekf2_ev_fusion(ul: dict, offset_s: float, sched: FieldSchedule, odo: np.ndarray, t_end_log_s: float) -> dict:
    """ekf2's EV-velocity rows in log time, matched to the scans sent (:data:`EV_MATCH_S`): a
    fusion timeline as the embedded replay records one (``t_s``, ``status``, ``innovation``,
    ``innovation_var``, ``nis``) plus ``scan`` (the scan index or -1), ``innovation_B`` (the
    innovation in body axes, by ekf2's attitude) and ``frame`` NED. Status: ``initialised`` (the
    velocity reset to EV when its fusion starts with no other aiding), ``reset`` (any later
    reset to EV), ``fused``, ``rejected_gate`` (``innovation_rejected``), ``not_fused``."""
    src = ul.get("estimator_aid_src_ev_vel")
    empty = {"t_s": [], "status": [], "innovation": [], "innovation_var": [], "nis": [], "scan": [],
             "innovation_B": [], "frame": "NED (ekf2: state - observation)"}
    if src is None or src["timestamp"].size == 0:
        return empty
    ts = np.asarray(src["timestamp_sample"], float) * 1e-6
    pub = np.asarray(src["timestamp"], float) * 1e-6
    t_log = ts - offset_s
    keep = (t_log >= sched.t_s[0] - 1e-9) & (t_log <= t_end_log_s + 1e-9)
    innov = _vec(src, "innovation")[keep]
    var = _vec(src, "innovation_variance")[keep]
    fused = np.asarray(src["fused"], bool)[keep]
    rej = np.asarray(src["innovation_rejected"], bool)[keep]
    t_log, pub = t_log[keep], pub[keep]
    status = np.where(fused, "fused", np.where(rej, "rejected_gate", "not_fused")).astype(object)
    t_reset = reset_times(ul)
    if t_reset.size:
        order = np.argsort(pub, kind="stable")
        i = match_nearest(pub[order], t_reset, 1e-3)  # published in the same ekf2 cycle as its row
        status[order[i[i >= 0]]] = "reset"
        first = np.flatnonzero(status == "reset")
        if first.size and not np.any(np.isin(status[: first[0]], ["fused", "rejected_gate"])):
            status[first[0]] = "initialised"  # the start of EV fusion with no other aiding: ekf2 resets to it
    j = match_nearest(np.array([e.t_valid_s for e in sched.ev], float), t_log, EV_MATCH_S)
    idx = np.array([e.scan for e in sched.ev], int)
    scan = np.where(j >= 0, idx[np.maximum(j, 0)] if idx.size else -1, -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        nis = np.where(np.isin(status, ["fused", "rejected_gate"]), np.sum(innov**2 / var, axis=1), np.nan)
    R = _attitude_at(ul, t_log + offset_s, odo) if t_log.size else None
    innov_B = R.inv().apply(np.nan_to_num(innov)) if R is not None else np.zeros((0, 3))
    innov_B[~np.isfinite(innov).all(axis=1)] = np.nan
    return {"t_s": t_log.tolist(), "status": [str(x) for x in status], "innovation": innov.tolist(),
            "innovation_var": var.tolist(), "nis": nis.tolist(), "scan": scan.tolist(), "innovation_B": innov_B.tolist(),
            "frame": "NED (ekf2: state - observation)"}


def reset_times(ul: dict) -> np.ndarray:
    """PX4 times [s] ekf2 reset its velocity to EV (``estimator_event_flags``): the rows where
    ``information_event_changes`` counts up and ``reset_vel_to_vision`` is set (ekf2 publishes
    the last flags again every second; only a new count is a new event)."""
    ev = ul.get("estimator_event_flags")
    if ev is None or "reset_vel_to_vision" not in ev or ev["timestamp"].size == 0:
        return np.zeros(0)
    n = np.asarray(ev["information_event_changes"], np.int64)
    new = np.r_[n[0] > 0, np.diff(n) != 0]
    return np.asarray(ev["timestamp"], float)[new & np.asarray(ev["reset_vel_to_vision"], bool)] * 1e-6


def _intervals(t: np.ndarray, flag: np.ndarray, t0: float, t1: float) -> float:
    """Seconds of [t0, t1] a piecewise-constant flag (set at stamps ``t``) is true."""
    if t.size == 0 or t1 <= t0:
        return 0.0
    edges = np.clip(np.r_[t, t1], t0, t1)
    return float(np.sum(np.diff(edges) * flag))


def land_detector_summary(ul: dict, offset_s: float, window_s: list) -> dict:
    """The land detector while the log played: ``landed`` throughout (disarmed), and how long it
    said "at rest" (zero-gyro updates run then) inside the moving part ``window_s`` (log time)."""
    d = ul.get("vehicle_land_detected")
    if d is None or d["timestamp"].size == 0:
        return {"logged": False}
    t = np.asarray(d["timestamp"], float) * 1e-6 - offset_s
    landed = np.asarray(d["landed"], bool)
    at_rest = np.asarray(d["at_rest"], bool)
    out: dict = {"logged": True, "landed_throughout": bool(landed[t >= t[0]].all())}
    if len(window_s) == 2:
        t0, t1 = window_s
        out["moving_window_s"] = [t0, t1]
        out["at_rest_s_in_moving_window"] = _intervals(t, at_rest, t0, t1)
        out["moving_window_length_s"] = float(t1 - t0)
    return out


# ----------------------------------------------------------------------------- the replay
def _rms(d: np.ndarray) -> dict:
    d = np.asarray(d, float).reshape(-1, 3)
    ok = np.isfinite(d).all(axis=1)
    return {ax: float(np.sqrt(np.mean(d[ok, i] ** 2))) if ok.any() else float("nan") for i, ax in enumerate("xyz")}


def _interp_rows(t: np.ndarray, tq: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` (T, 3) sampled at ``t`` (T,), linearly at ``tq``; NaN outside ``t``'s span."""
    tq = np.asarray(tq, float)
    if t.size < 2:
        return np.full((tq.size, 3), np.nan)
    out = np.column_stack([np.interp(tq, t, y[:, i]) for i in range(3)])
    out[(tq < t[0]) | (tq > t[-1])] = np.nan
    return out


def match_nearest(t_ref: np.ndarray, t_q: np.ndarray, tol_s: float) -> np.ndarray:
    """For each ``t_q`` the index of the nearest ``t_ref`` (sorted) within ``tol_s``, else -1."""
    t_ref = np.asarray(t_ref, float)
    t_q = np.asarray(t_q, float)
    if t_ref.size == 0:
        return np.full(t_q.size, -1, int)
    j = np.clip(np.searchsorted(t_ref, t_q), 0, t_ref.size - 1)
    jm = np.clip(j - 1, 0, t_ref.size - 1)
    j = np.where(np.abs(t_ref[jm] - t_q) < np.abs(t_ref[j] - t_q), jm, j)
    return np.where(np.abs(t_ref[j] - t_q) <= tol_s, j, -1)


def _compare(emb: dict, inp: ReplayInputs, sched: FieldSchedule, ekf_t: np.ndarray, ekf_v_B: np.ndarray,
             fusion_rows: dict) -> tuple[dict, dict]:
    """ekf2 against the radar (``consistency``) and against the embedded EKF (``comparison``),
    body axes, over the embedded replay's moving part."""
    window = (emb.get("consistency") or {}).get("moving_window_s") or []
    vel = emb["velocity"]
    valid = np.asarray(vel["valid"], bool)
    v_B_radar = np.asarray(vel["v_B_radar_m_s"], float).reshape(-1, 3)
    t_arr = np.asarray(vel["t_s"], float)
    con: dict = {"moving_window_s": window, "moving_speed_m_s": (emb.get("consistency") or {}).get("moving_speed_m_s"),
                 "nan_free": bool(ekf_v_B.size and np.all(np.isfinite(ekf_v_B)))}
    cmp: dict = {"moving_window_s": window}
    if len(window) != 2:
        return con, cmp
    t0, t1 = window
    tv = sched.scan_valid_t_s
    mov = valid & (t_arr >= t0) & (t_arr <= t1)
    # ODOMETRY (what ekf2 publishes, in real time) at the scan's validity time, as the radar's
    # mount moves: v_B + omega x l, omega the logged gyro there
    gyro = np.column_stack([np.interp(tv, sched.t_s, sched.gyro_B_rad_s[:, i]) for i in range(3)])
    v_odo = _interp_rows(ekf_t, tv, ekf_v_B) + np.cross(gyro, np.asarray(inp.p_BR_B_m, float))
    con["odometry_rms_m_s"] = _rms(v_odo[mov] - v_B_radar[mov])
    con["odometry_n"] = int(np.isfinite(v_odo[mov]).all(axis=1).sum())
    # ekf2's own prediction of the scan (its innovation, prior, at the validity time) in body axes
    scan = np.asarray(fusion_rows["scan"], int)
    st = np.array(fusion_rows["status"])
    iB = np.asarray(fusion_rows["innovation_B"], float).reshape(-1, 3)
    tested = np.isin(st, ["fused", "rejected_gate"]) & (scan >= 0)
    tested &= np.isin(scan, np.flatnonzero(mov))
    con["prior_rms_m_s"] = _rms(iB[tested])
    con["prior_n"] = int(tested.sum())
    # ekf2 body velocity at the scan's arrival, less the radar's (the embedded one's snapshot figure)
    v_arr = _interp_rows(ekf_t, t_arr, ekf_v_B)
    con["snapshot_rms_m_s"] = _rms(v_arr[mov] - v_B_radar[mov])
    # the two EKFs: their predictions of the same scan before fusing it (body axes, each its own
    # prior at the scan's time) and their body velocities at the scan's arrival
    emb_rv = (emb.get("fusion_timeline") or {}).get("radar_velocity") or {}
    if emb_rv:
        est = np.array(emb_rv["status"])
        y = np.array([v if len(v) == 3 else [np.nan] * 3 for v in emb_rv["innovation"]], float).reshape(-1, 3)
        d_emb = np.full((t_arr.size, 3), np.nan)
        n = min(t_arr.size, y.shape[0])
        ok = np.isin(est[:n], ["fused", "rejected_gate"])
        d_emb[:n][ok] = -(y[:n][ok] @ np.asarray(inp.R_BR, float).T)
        d_ekf2 = np.full((t_arr.size, 3), np.nan)
        d_ekf2[scan[tested]] = iB[tested]
        both = mov & np.isfinite(d_emb).all(axis=1) & np.isfinite(d_ekf2).all(axis=1)
        cmp["prior_rms_m_s"] = _rms(d_emb[both] - d_ekf2[both])
        cmp["prior_n"] = int(both.sum())
    v_emb = np.asarray(vel.get("v_B_ekf_m_s", []), float).reshape(-1, 3)
    if v_emb.shape[0] == t_arr.size:
        cmp["snapshot_rms_m_s"] = _rms(v_emb[mov] - v_arr[mov])
        cmp["snapshot_n"] = int((np.isfinite(v_emb[mov]).all(axis=1) & np.isfinite(v_arr[mov]).all(axis=1)).sum())
    return con, cmp


def synthesised_signals(sched: FieldSchedule, preroll_s: float, preroll_steps: int) -> list[dict]:
    """Everything ekf2 saw that the log does not hold as such, with its source (the report's
    ``synthesised``)."""
    out = [{"signal": "pre-roll IMU" + (" and barometer" if sched.has_baro else ""),
            "source": f"the log's first {sched.preroll_k.size} IMU samples (its still start), played round "
                      f"{preroll_steps / max(sched.preroll_k.size, 1):.1f} times over {preroll_s:.2f} s of PX4 time before "
                      "the log's own first sample",
            "why": "ekf2 aligns its tilt on a still IMU before the log starts"}]
    if sched.has_baro:
        out.append({"signal": "baro temperature", "source": f"constant {BARO_TEMPERATURE_DEGC:g} degC",
                    "why": "sensor_msgs/FluidPressure has none; PX4 uses it for air density, not for the baro height"})
    return out


async def _field_async(inp: ReplayInputs, sched: FieldSchedule, install, cfg: Px4ReplayConfig, params) -> dict:
    from harness.autopilots.px4 import session as be
    from harness.autopilots.px4.bridge import HilBridge
    from harness.autopilots.px4.runner import Px4RunConfig, Px4Runner

    run_dir = replay_run_dir(cfg)
    be.check_instance_ports(cfg.instance)
    runner = Px4Runner(install, run_dir, Px4RunConfig(
        instance=cfg.instance, extra_params=(*((p.name, p.value) for p in params), *tuple(cfg.extra_params))))
    bridge = HilBridge(cfg.instance, stall_timeout_s=cfg.stall_timeout_s, physics_dt_s=sched.clock.dt_median_s,
                       alive_check=runner.poll, ev_R_BR=np.asarray(inp.R_BR, float), ev_elevation_var_m2_s2=None,
                       send_truth=False)
    thread = _FieldLockstep(sched, bridge, cfg)
    rows, stats, error = await run_lockstep_session(runner, bridge, thread, cfg)
    return {"rows": rows, "stats": vars(stats), "error": error, "thread": thread, "runner": runner, "bridge": bridge,
            "run_dir": run_dir}


def replay_field_px4(inp: ReplayInputs, emb: dict, install, config: Px4ReplayConfig | None = None,
                     align_s: float = 1.0, name: str = "log") -> dict:
    """Replay field log ``inp`` through PX4 SITL's ekf2 (see the module docstring), beside the
    embedded replay ``emb`` of the same inputs (its scan estimates, trigger lag, noise model and
    moving part are used, and its figures set beside ekf2's).

    Returns the replay result with ekf2's ``ekf``, ``fusion``, ``fusion_timeline`` and
    ``consistency`` at the top, ``embedded`` (the embedded EKF's), ``comparison`` (the two EKFs),
    ``synthesised``, ``parameters["px4"]`` and ``px4`` (run folder, ULog, clocks, EV timing, bridge
    counts, land detector).

    Raises
    ------
    ReplayError
        The log cannot be scheduled (:func:`build_field_schedule`).
    Px4ReplayError
        PX4 died, lockstep stalled, no ODOMETRY (``.partial`` holds what was recorded).
    """
    from scipy.spatial.transform import Rotation

    from harness.autopilots.embedded.consistency import fusion_summary

    cfg = config or Px4ReplayConfig()
    ep = (emb.get("parameters") or {}).get("ekf") or {}
    sched = build_field_schedule(inp, emb["velocity"], float(ep.get("radar_velocity_noise_m_s", 0.0)),
                                 float(ep.get("radar_velocity_noise_rel", 0.0)), align_s, name)
    if not sched.ev:
        raise ReplayError(f"{name}: no valid radar scan to send to ekf2 ({sched.not_sent})")
    params = field_px4_params(has_baro=sched.has_baro, has_range=False, p_BR_B_m=inp.p_BR_B_m,
                              ev_age_s=sched.ev_age_mean_s, baro_age_s=sched.baro_age_s,
                              gyro_noise_rad_s_rt_hz=ep.get("gyro_noise_rad_s_rt_hz"),
                              accel_noise_m_s2_rt_hz=ep.get("accel_noise_m_s2_rt_hz"))
    s = asyncio.run(_field_async(inp, sched, install, cfg, params))
    thread, runner, bridge, run_dir = s["thread"], s["runner"], s["bridge"], s["run_dir"]
    off = thread.offset_s if math.isfinite(thread.offset_s) else 0.0
    a = np.array(s["rows"], float).reshape(-1, 11)
    t_end = float(sched.t_s[-1])
    keep = ((a[:, 0] - off >= sched.t_s[0] - 1e-9) & (a[:, 0] - off <= t_end + 1e-9)) if math.isfinite(thread.offset_s) \
        else np.zeros(a.shape[0], bool)
    odo = a[keep]
    ulogs = [str(u) for u in runner.ulogs()]
    px4 = {"run_dir": str(run_dir), "version": str(install.version), "console_log": str(runner.log_path), "ulogs": ulogs,
           "time_offset_s": off, "preroll_steps": thread.preroll_steps, "preroll_s": thread.preroll_s,
           "preroll_extended_s": thread.preroll_extended_steps * sched.clock.dt_median_s,
           "lockstep_since_s": (bridge.stats.lockstep_since_usec or 0) * 1e-6,
           "lockstep_wall_s": thread.wall_s, "completed": thread.done,
           "bridge": {k: v for k, v in vars(bridge.stats).items() if k != "other_messages"},
           "odometry_stats": s["stats"], "clock": sched.clock.summary(), "streams": list(sched.notes),
           "ev_timing": sched.ev_timing(), "not_sent": sched.not_sent}
    ekf_t = odo[:, 0] - off
    ekf_v_N = odo[:, 4:7]
    R = Rotation.from_quat(odo[:, 7:11]) if odo.shape[0] else None
    ekf_v_B = R.inv().apply(ekf_v_N) if R is not None else np.zeros((0, 3))
    partial = {"px4": px4, "ekf": {"t_s": ekf_t.tolist(), "v_N_m_s": ekf_v_N.tolist()}}
    if s["error"] is not None:
        raise Px4ReplayError(f"PX4 replay failed: {type(s['error']).__name__}: {s['error']} (logs in {run_dir})",
                             partial) from s["error"]
    if odo.shape[0] == 0:
        raise Px4ReplayError(f"PX4 replay: no ODOMETRY inside the log's time span (logs in {run_dir})", partial)
    if not ulogs:
        raise Px4ReplayError(f"PX4 replay: PX4 wrote no ULog (logs in {run_dir}); ekf2's fusion cannot be read", partial)
    ul = read_ekf2_ulog(ulogs[-1])
    rows = ekf2_ev_fusion(ul, off, sched, a, t_end)
    valid = np.asarray(emb["velocity"]["valid"], bool)
    timeline = {"radar_velocity": rows}
    summary = fusion_summary({"radar_velocity": rows}, valid)
    rv = summary.get("radar_velocity", {})
    if rv:
        matched = np.asarray(rows["scan"], int)
        st = np.array(rows["status"])
        rv["n_rows"] = len(rows["status"])
        rv["rows_unmatched"] = int(np.sum(matched < 0))
        rv["scans_sent"] = len(sched.ev)
        rv["scans_with_a_row"] = int(np.unique(matched[matched >= 0]).size)
        rv["fused_fraction_of_valid_scans"] = float(
            np.unique(matched[(matched >= 0) & np.isin(st, ["fused", "initialised", "reset"])]).size / max(int(valid.sum()), 1))
    flags = ul.get("estimator_event_flags") or {}
    if "vision_data_stopped" in flags:
        n = np.asarray(flags["warning_event_changes"], np.int64)
        new = np.r_[n[:1] > 0, np.diff(n) != 0]
        rv["vision_data_stopped"] = int(np.sum(new & np.asarray(flags["vision_data_stopped"], bool)
                                               & (np.asarray(flags["timestamp"], float) * 1e-6 - off >= sched.t_s[0])))
    con, cmp = _compare(emb, inp, sched, ekf_t, ekf_v_B, rows)
    px4["land_detector"] = land_detector_summary(ul, off, con.get("moving_window_s") or [])
    ekf: dict = {"t_s": ekf_t.tolist(), "p_N_m": odo[:, 1:4].tolist(), "v_N_m_s": ekf_v_N.tolist(),
                 "v_B_m_s": ekf_v_B.tolist(), "q_NB": odo[:, 7:11].tolist()}
    bias = ul.get("estimator_sensor_bias")
    if bias is not None and bias["timestamp"].size:
        tb = np.asarray(bias["timestamp"], float) * 1e-6 - off
        sel = (tb >= sched.t_s[0]) & (tb <= t_end)
        ekf["bias_t_s"] = tb[sel].tolist()
        for key, unit in (("gyro_bias", "rad_s"), ("accel_bias", "m_s2")):
            ekf[f"{key}_B_{unit}"] = _vec(bias, key)[sel].tolist()
            ekf[f"{key}_std_{unit}"] = np.sqrt(np.maximum(_vec(bias, f"{key}_variance")[sel], 0.0)).tolist()
    vel = dict(emb["velocity"])
    t_arr = np.asarray(vel["t_s"], float)
    vel["v_B_embedded_m_s"] = vel.get("v_B_ekf_m_s", [])
    vel["v_B_ekf_m_s"] = _interp_rows(ekf_t, t_arr, ekf_v_B).tolist()
    vel["t_valid_px4_s"] = sched.scan_valid_t_s.tolist()
    embedded = {k: emb[k] for k in ("ekf", "fusion", "fusion_timeline", "consistency", "parameters") if k in emb}
    parameters = dict(emb.get("parameters") or {})
    parameters["px4"] = {"set": [{"name": p.name, "value": p.value, "why": p.why} for p in params],
                         "applied": {k: v for k, v in sorted(runner.params.items())},
                         "version": str(install.version)}
    return {**{k: v for k, v in emb.items() if k not in ("ekf", "fusion", "fusion_timeline", "consistency", "parameters")},
            "velocity": vel, "ekf": ekf, "fusion": summary, "fusion_timeline": timeline, "consistency": con,
            "embedded": embedded, "comparison": cmp, "parameters": parameters, "px4": px4,
            "synthesised": synthesised_signals(sched, thread.preroll_s, thread.preroll_steps)}
