"""The simulated world: frames and conventions, the JSBSim vehicle, IMU/baro/mag, wind, pose history, and the simulation loop with its radar aiding. Imports only ``uavsar`` and ``radar_emulator``."""
