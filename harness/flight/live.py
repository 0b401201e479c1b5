"""What a live flight adds to its log while it flies: paths, the checks so far, the synthetic array.

`uavsar sim` and `uavsar fly --live` serve the flight log over the Foxglove WebSocket protocol as it
is written (:class:`harness.logs.live.LiveServer` mirrors the writer). The log hook
(:mod:`harness.flight.log_hook`) gives IMU, truth and autopilot odometry, both radars' detections,
flow and range; :class:`LiveFlight`, one more physics-step hook, adds:

=====================  ======================================================================
``/truth/path``,       nav_msgs/Path once a second (vehicle time): the last `PATH_SPAN_S` of
``/autopilot/path``    the pose at `PATH_RATE_HZ`
``/checks``            std_msgs/String (JSON) once a second: the figures so far (velocity MAE
                       against truth in the air, max tilt, ground contacts, landed) and the
                       checks on them, with mode, armed and landed state
``/sar/window``        the motion gate's decision on every window of 5 radar frames flown in
                       the air (10 Hz while airborne)
``/sar/image``         each accepted window's range-angle image ``|img_RA|`` (delay-and-sum)
``/sar/points``        each accepted window's U-Net point cloud (radar frame; z, velocity, snr 0)
=====================  ======================================================================

The windows are gated with the autopilot's velocity and attitude at each frame's mid time, as the
report does after the flight (`harness.flight.report.sar_windows`), but over every airborne window
rather than the mission's passes; the report's figures stay the post-flight ones. Imaging runs in a
worker thread so that the physics does not wait for it; a worker that falls more than
`MAX_QUEUED_WINDOWS` behind drops windows and counts them (``dropped_windows``).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation

from harness.autopilots.embedded.commander import LandedState
from harness.flight.checks import evaluate_checks
from harness.logs.schema import Topic

log = logging.getLogger(__name__)

PATH_RATE_HZ = 5.0
"""Poses a second in the live paths."""
PATH_SPAN_S = 60.0
"""Vehicle seconds of path each path message holds (300 poses at 5 Hz: 30 kB of CDR)."""
STATUS_PERIOD_S = 1.0
"""Vehicle seconds between two path and checks messages."""
MAX_QUEUED_WINDOWS = 50
"""Windows waiting for the imaging worker (5 s of flight); beyond it, windows are dropped."""
WINDOW_FRAMES = 5
"""Radar frames in a synthetic-array window (0.5 s at 10 Hz, as the report's)."""


class LiveFlight:
    """A physics-step hook (``on_step(out, ap)``) writing the live topics into ``writer``.

    Parameters
    ----------
    writer : the flight's `harness.logs.writer.FlightLogWriter` (mirrored to the live view).
    front_mount : the front radar's mount (``SimConfig.front_mount``).
    checks : the checks shown on ``/checks`` (`missions.common.Check`).
    pointcloud_model : a `uavsar.pointcloud.infer.PointCloudModel`, or None (no ``/sar/points``).
    physics_rate_hz : the simulation's step rate.
    """

    def __init__(self, writer, front_mount, checks, pointcloud_model=None, physics_rate_hz: float = 250.0) -> None:
        from uavsar.radar_config import iwr1843

        self.writer, self.front_mount, self.checks = writer, front_mount, tuple(checks)
        self.radar = iwr1843()
        self.model = pointcloud_model
        self._decim = max(1, int(round(physics_rate_hz / 50.0)))
        self._path_decim = max(1, int(round(50.0 / PATH_RATE_HZ)))
        self._k = 0
        self._k50 = 0
        n_path = int(PATH_SPAN_S * PATH_RATE_HZ)
        self._truth_path: deque = deque(maxlen=n_path)
        self._est_path: deque = deque(maxlen=n_path)
        self._est: deque = deque(maxlen=150)  # (t, v_N, q_NB) at 50 Hz: 3 s, more than a window's span
        self._frames: deque = deque(maxlen=WINDOW_FRAMES)
        self._t_status = -math.inf
        self._err_sum = np.zeros(3)
        self._n_air = 0
        self._max_tilt = math.nan
        self._contacts = 0
        self._ground_prev = True
        self._landed = 0
        self.windows = 0
        self.accepted = 0
        self.dropped_windows = 0
        self._queue: queue.Queue = queue.Queue(maxsize=MAX_QUEUED_WINDOWS)
        self._worker = threading.Thread(target=self._work, name="uavsar-live-sar", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ physics thread
    def on_step(self, out, ap) -> None:
        self._k += 1
        if self._k % self._decim == 0:
            self._sample(out.state, ap.odometry())
        if out.radar is not None:
            od = ap.odometry()
            self._frames.append((out.radar, od.landed_state is LandedState.IN_AIR))
            if len(self._frames) == WINDOW_FRAMES and all(air for _, air in self._frames):
                window = [f for f, _ in self._frames]
                v_R, ok = self._velocity_R([f.t_mid_s for f in window])
                if ok:
                    try:
                        self._queue.put_nowait((window, v_R))
                    except queue.Full:
                        self.dropped_windows += 1

    def _sample(self, s, od) -> None:
        self._k50 += 1
        self._est.append((s.t_s, np.asarray(od.v_N, float), np.asarray(od.q_NB, float)))
        if self._k50 % self._path_decim == 0:
            self._truth_path.append((s.t_s, np.asarray(s.p_N, float), np.asarray(s.q_NB, float)))
            self._est_path.append((s.t_s, np.asarray(od.p_N, float), np.asarray(od.q_NB, float)))
        air = od.landed_state is LandedState.IN_AIR
        if air:
            self._err_sum += np.abs(np.asarray(od.v_N, float) - np.asarray(s.v_N, float))
            self._n_air += 1
            R = Rotation.from_quat(s.q_NB).as_matrix()
            tilt = math.degrees(math.acos(float(np.clip(R[2, 2], -1.0, 1.0))))
            self._max_tilt = tilt if math.isnan(self._max_tilt) else max(self._max_tilt, tilt)
            if s.on_ground and not self._ground_prev:
                self._contacts += 1
        self._ground_prev = bool(s.on_ground)
        self._landed = int(bool(s.on_ground) and not od.armed)
        if s.t_s - self._t_status >= STATUS_PERIOD_S - 1e-9:
            self._t_status = s.t_s
            self._publish_status(s.t_s, od)

    def _velocity_R(self, t_mid: list[float]) -> tuple[np.ndarray, bool]:
        """The autopilot's velocity in the front radar's frame at the frames' mid times."""
        if len(self._est) < 2:
            return np.zeros((len(t_mid), 3)), False
        t = np.array([e[0] for e in self._est])
        if t_mid[0] < t[0]:
            return np.zeros((len(t_mid), 3)), False
        v = np.stack([e[1] for e in self._est])
        q = np.stack([e[2] for e in self._est])
        tm = np.asarray(t_mid, float)
        v_N = np.stack([np.interp(tm, t, v[:, k]) for k in range(3)], axis=1)
        R_NB = Rotation.from_quat(q[np.clip(np.searchsorted(t, tm), 0, t.size - 1)]).as_matrix()
        return np.einsum("ij,nkj,nk->ni", self.front_mount.R_BR.T, R_NB, v_N), True

    def figures(self) -> dict:
        """The figures so far, as the report names them."""
        mae = self._err_sum / self._n_air if self._n_air else np.full(3, math.nan)
        return {"odometry": {"velocity_mae_m_s": float(np.max(mae)), "velocity_mae_m_s_axes": mae.tolist()},
                "stability": {"max_tilt_deg": self._max_tilt, "ground_contacts_in_flight": self._contacts,
                              "landed": self._landed},
                "sar": {"windows": self.windows, "accepted": self.accepted,
                        "acceptance_rate": self.accepted / self.windows if self.windows else math.nan}}

    def _publish_status(self, t_s: float, od) -> None:
        w = self.writer
        for topic, path in ((Topic.TRUTH_PATH, self._truth_path), (Topic.AUTOPILOT_PATH, self._est_path)):
            if path:
                w.write_path(topic, t_s, np.array([p[0] for p in path]), np.stack([p[1] for p in path]),
                             np.stack([p[2] for p in path]))
        figs = self.figures()
        doc = {"t_s": t_s, "mode": od.mode.name, "armed": bool(od.armed), "landed_state": od.landed_state.name,
               "figures": figs, "checks": evaluate_checks(figs, self.checks)}
        w.write_checks(t_s, doc)

    # ------------------------------------------------------------------ imaging worker
    def _work(self) -> None:
        from uavsar.sar.beamformers import BeamformerKind, make_beamformer
        from uavsar.sar.gate import GatePreset, accept_window

        das = make_beamformer(BeamformerKind.DAS_FAR_FIELD)
        bp = None
        while True:
            item = self._queue.get()
            if item is None:
                return
            window, v_R = item
            try:
                t0s = np.array([f.t0_s for f in window])
                if any(f.front_adc is None for f in window):
                    continue  # truth aiding renders no cubes
                ap, dec = accept_window(self.radar, [f.front_adc for f in window], t0s, v_R, GatePreset.PAPER)
                self.windows += 1
                self.accepted += int(dec.accepted)
                w0 = float(t0s[0])
                reasons = ",".join(getattr(r, "value", str(r)) for r in dec.reasons)
                self.writer.write_sar_window(w0, bool(dec.accepted), reasons, t_start_s=w0,
                                             t_end_s=float(t0s[-1] + self.radar.frame.frame_period_s),
                                             n_frames=len(window))
                if not dec.accepted or ap is None:
                    continue
                self.writer.write_image(w0, np.abs(das(ap).img_RA))
                if self.model is not None:
                    from uavsar.sar.beamformers import Backprojection
                    from uavsar.sar.imaging import model_input

                    bp = bp or Backprojection()
                    pts = np.asarray(self.model.points(model_input(bp(ap), self.radar)), float).reshape(-1, 2)
                    self.writer.write_sar_points(w0, np.concatenate([pts, np.zeros((pts.shape[0], 3))], axis=1))
            except Exception:  # the live view must not end the flight
                log.exception("live view: imaging a window")

    def close(self, timeout_s: float = 30.0) -> None:
        """Let the worker finish the windows queued (at most ``timeout_s`` of wall time) and stop it."""
        if self._worker.is_alive():
            try:
                self._queue.put(None, timeout=timeout_s)
            except queue.Full:
                pass
            self._worker.join(timeout_s)
