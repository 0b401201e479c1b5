"""Record a simulated flight into the MCAP flight log as it flies.

Called by the physics loop once per step. What goes in (topics in ``harness.logs.schema.Topic``):
IMU at the physics rate; truth and autopilot odometry at 50 Hz; per radar frame the flow and range
sent to the autopilot, the front radar's on-chip detections, the down radar's detection (the
altimeter's floor return as a one-point cloud), and the down radar's ADC cube
(the first ``down_adc_loops`` chirp loops: what the altimeter uses, so a replay can re-run it;
the full 100-loop cube is 300 kB a frame). ``front_adc=True`` also logs the front radar's full
cubes (144 kB a frame) so the synthetic array can be re-formed from the log.

After the flight: the gate's decision on every window and the pass's maps (`write_pass_maps`).

The writer flushes a chunk every 0.5 s of sim time, so a killed run leaves a readable file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.logs.schema import Topic
from harness.logs.writer import FlightLogWriter


@dataclass(frozen=True)
class LogOptions:
    down_adc_loops: int = 8
    front_adc: bool = False
    odometry_rate_hz: float = 50.0


def down_points_N5(altitude) -> np.ndarray:
    """The down radar's detection as a point cloud: the tracked floor return ``[range, 0, 0, 0, snr_db]``
    on its boresight (radar frame, x along it), or no point when the altimeter had none."""
    if altitude is None or not altitude.valid or not np.isfinite(altitude.range_m):
        return np.zeros((0, 5))
    return np.array([[float(altitude.range_m), 0.0, 0.0, 0.0, float(altitude.snr_db)]])


class FlightLogRecorder:
    def __init__(self, path: Path, physics_rate_hz: float, options: LogOptions = LogOptions(), metadata: dict | None = None,
                 mirror=None) -> None:
        self.writer = FlightLogWriter(path, metadata=metadata, mirror=mirror)
        self.options = options
        self._decim = max(1, int(round(physics_rate_hz / options.odometry_rate_hz)))
        self._k = 0
        self.path = Path(path)

    def on_step(self, out, ap) -> None:
        w = self.writer
        s = out.state
        imu = out.imu
        w.write_imu(imu.t_s, imu.accel_B_m_s2, imu.gyro_B_rad_s)
        self._k += 1
        if self._k % self._decim == 0:
            w.write_odometry(Topic.TRUTH_ODOMETRY, s.t_s, s.p_N, s.v_N, s.q_NB)
            if ap is not None:
                od = ap.odometry()
                w.write_odometry(Topic.AUTOPILOT_ODOMETRY, s.t_s, od.p_N, od.v_N, od.q_NB)
        fr = out.radar
        if fr is not None:
            w.write_flow(fr.t_mid_s, fr.flow)
            w.write_range(fr.t_mid_s, fr.range)
            w.write_points(Topic.RADAR_FRONT_POINTS, fr.t_mid_s, np.asarray(fr.front_points, float).reshape(-1, 5))
            w.write_points(Topic.RADAR_DOWN_POINTS, fr.t_mid_s, down_points_N5(fr.altitude), frame_id="radar_down")
            down = getattr(fr, "down_adc", None)
            if down is not None and self.options.down_adc_loops > 0:
                w.write_adc(Topic.RADAR_DOWN_ADC, fr.t_mid_s, "IWR6843-ODS", down[: self.options.down_adc_loops])
            if self.options.front_adc and fr.front_adc is not None:
                w.write_adc(Topic.RADAR_FRONT_ADC, fr.t_mid_s, "IWR1843", fr.front_adc)

    def write_sar_windows(self, timeline: list[dict]) -> None:
        for win in timeline:
            self.writer.write_sar_window(win["t0_s"], win["accepted"], ",".join(win["reasons"]), t_start_s=win["t0_s"],
                                         t_end_s=win["t0_s"] + 0.5, n_frames=5)

    def write_pass_maps(self, maps) -> None:
        """The pass's occupancy grids (`harness.flight.mapping.PassMaps`) on ``/map/unet``,
        ``/map/cfar`` and ``/map/lidar`` (nav_msgs/OccupancyGrid, world frame), stamped at the last
        window's start."""
        g = maps.geometry
        lidar = np.where(maps.lidar_XY, 100, -1).astype(np.int8).T
        for topic, occ in ((Topic.MAP_UNET, maps.unet.ros_occupancy_YX()), (Topic.MAP_CFAR, maps.cfar.ros_occupancy_YX()),
                           (Topic.MAP_LIDAR, lidar)):
            self.writer.write_occupancy_grid(topic, maps.t_s, occ, g.resolution_m, (g.x0_m, g.y0_m))

    def close(self) -> None:
        self.writer.close()
