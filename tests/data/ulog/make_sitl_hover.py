"""Regenerate ``sitl_hover_v1_15_3.ulg.xz`` from a PX4 SITL ULog of ``uavsar fly`` (README.md here).

    python tests/data/ulog/make_sitl_hover.py SRC.ulg [--t-end-s 12]

Keeps, with pyulog, the topics ``harness.logs.ulog.read_ulog`` reads, every ``estimator_aid_src_*``
topic, the land detector and PX4's ground truth (for the tests' truth), over the first ``t_end_s``
seconds of the log; every other topic's data is left out (its format stays in the definitions),
and the parameters, info and text messages up to ``t_end_s`` are kept. Nothing is resampled: each
kept row is as PX4's logger wrote it. pyulog writes the file back in time order (no sync or dropout
records: the source had no dropouts).
"""

from __future__ import annotations

import argparse
import lzma
from pathlib import Path

from pyulog import ULog

KEEP = ("sensor_combined", "vehicle_imu", "vehicle_air_data", "sensor_baro", "vehicle_magnetometer", "sensor_mag",
        "vehicle_odometry", "vehicle_local_position", "vehicle_attitude", "vehicle_land_detected",
        "vehicle_local_position_groundtruth", "vehicle_attitude_groundtruth")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("--t-end-s", type=float, default=12.0)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("sitl_hover_v1_15_3.ulg.xz"))
    a = ap.parse_args()
    u = ULog(str(a.src))
    lim = u.start_timestamp + int(a.t_end_s * 1e6)
    kept = [d for d in u.data_list if d.name in KEEP or d.name.startswith("estimator_aid_src_")]
    for d in kept:
        m = d.data["timestamp"] <= lim
        d.data = {k: v[m] for k, v in d.data.items()}
    u.data_list[:] = [d for d in kept if len(d.data["timestamp"])]
    u.logged_messages[:] = [m for m in u.logged_messages if m.timestamp <= lim]
    u.changed_parameters[:] = [c for c in u.changed_parameters if c[0] <= lim]
    tmp = a.out.with_suffix("")
    u.write_ulog(str(tmp))
    a.out.write_bytes(lzma.compress(tmp.read_bytes(), preset=9))
    tmp.unlink()
    print(f"{a.out}: {a.out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
