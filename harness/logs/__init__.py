"""Flight logs (MCAP with ROS 2 message types) and field-log readers.

- :mod:`harness.logs.schema`: topics, the custom ``uavsar_msgs`` definitions, the type store and
  the typed records the reader yields.
- :mod:`harness.logs.writer`: :class:`FlightLogWriter` (chunked MCAP, crash-tolerant).
- :mod:`harness.logs.reader`: :class:`FlightLogReader` (our MCAP and ROS 2 db3 logs).
- :mod:`harness.logs.fieldlog`: ROS 1 / ROS 2 field bags with a YAML topic / extrinsics map.
- :mod:`harness.logs.captures`: captures users bring (DCA1000 ADC, CSV / NPZ / bag point clouds).
- :mod:`harness.logs.ulog`: PX4 ULogs (:func:`read_ulog`: IMU, baro, mag, ekf2's estimate and aid
  sources; :func:`aid_source_summary`).

See ``docs/logs.md``.
"""
