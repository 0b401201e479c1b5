"""One frame or one window emulated at a pose, without a flight: ``uavsar emulate`` and ``uavsar image`` (the paper's Fig. 10)."""
