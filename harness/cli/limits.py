"""The range of every count, size, duration, speed and instance option of the command line.

A value outside its range is refused before any work starts (click's range check: exit status 2
with ``Invalid value for '--scatterers': 1000000000 is not in the range 1<=x<=100000``). Each
bound is a named constant with its reason; ``docs/reliability.md`` ("Limits") lists them.
"""

from __future__ import annotations

from harness.autopilots.px4.discover import MAX_INSTANCE

SEED_MAX = 2**32 - 1
"""Seeds are ``numpy.random.SeedSequence`` entropy: non-negative; 32 bits is every seed a test,
sweep or doc uses and keeps seeds printable in tables."""

INSTANCE_MAX = MAX_INSTANCE
"""Instance ``i`` takes UDP 14540 + i (and PX4's TCP 4560 + i): the port plan's
``harness.autopilots.px4.discover.MAX_INSTANCE``."""

SPEED_MIN_M_S, SPEED_MAX_M_S = 0.05, 3.0
"""Commanded lateral speed: below 0.05 m/s a lateral pass of 2.5 m takes minutes of vehicle time
and no synthetic-array window is accepted (the paper's gate: 0.3-0.7 m/s); above 3 m/s the
indoor scenes (6-11 m rooms) are crossed within a few frames."""

ALTITUDE_MIN_M, ALTITUDE_MAX_M = 0.2, 10.0
"""Emulated altitude: above the vehicle's rest height and the down radar's minimum range, below
the packaged scenes' ceilings."""

JITTER_MAX_M_S = 1.0
"""Odometry velocity noise per frame for ``uavsar image``: 1 m/s is twice the pass speed, far past
where the synthetic array focuses at all."""

MAX_RTF_MIN, MAX_RTF_MAX = 0.1, 100.0
"""Cap on the real-time factor of a free-running flight."""

SPEED_FACTOR_MIN, SPEED_FACTOR_MAX = 0.1, 10.0
"""Pace of ``uavsar sim`` (vehicle seconds per wall second, an upper bound): the embedded loop with
both radars runs at 1.3-2.5 on one core, so more than 10 only means "as fast as it can"; below 0.1
a client's wall-clock timeouts see a vehicle that barely moves."""

REPEATS_MAX = 1000
"""Timing repeats of a benchmark: 1000 frames is minutes; more only spends time."""

SCATTERERS_MAX = 100_000
"""Front-radar scatterers in ``bench emulator``: 50 times the benchmark's 2,000 (flights use 800).
Memory grows linearly with it (one billion grew to 24 GB and met the OOM killer)."""

TRAJECTORIES_MAX = 1000
"""Trajectories of ``bench odometry`` (the fixed set has 22; more are repeats of it)."""

SIM_S_MIN, SIM_S_MAX = 1.0, 600.0
"""Vehicle seconds of ``bench perf``: at least one second (ten radar frames) to time, at most ten
minutes of flight (at a real-time factor of 1.3 about eight minutes of wall time)."""

SCANS_MAX = 256
"""Velocity-error draws per noise level and scene in ``bench autofocus``."""

SCENES_MIN, SCENES_MAX = 3, 10_000
"""Scenes of a dataset: three for a training, validation and test split; 10,000 scenes of 8 scans
are about 1.5 GB of shards and days of emulation."""

SCANS_PER_SCENE_MAX = 64
"""Windows along one scene's lateral pass: the pass is 8 m at most, 64 windows of 0.5 s at
0.6 m/s already leave the room."""

EPOCHS_MAX = 10_000
"""Training epochs (the shipped model: 40)."""

TRAIN_SCANS_MAX = 10_000_000
"""``--max-train-scans`` (the paper: 213); an upper bound only to refuse nonsense."""

THREADS_MAX = 256
"""Torch CPU threads."""

WORKERS_MAX = 40
"""Concurrent sweep runs on one host: each holds an instance slot, of which there are 40."""
