"""One flight: orchestration (``fly``), the embedded lockstep, PX4 flights, the record, report and checks, plots, point clouds, and the flight-log hook."""
