# Synthetic-array acceptance rate against commanded lateral speed, embedded backend.
#   uavsar sweep harness/sweeps/examples/acceptance_vs_speed.yaml --workers 2
# 5 speeds x 3 seeds = 15 short flights (2 passes of 1.5 m each), about 25 s each with truth-aided
# radar, so the sweep takes a few minutes on 2 cores. With `aiding: emulated` (the full radar
# emulator in the loop) a flight takes 2.5-3 min on this machine: ~25 min for the sweep.
# The gate (uavsar.sar.gate.GatePreset.PAPER) accepts 0.30 <= |v_y| <= 0.70 m/s: expect high acceptance
# inside that window and none outside it.
name: acceptance_vs_speed
mission: lateral_pass
backend: embedded
aiding: truth             # truth-aided radar; 'emulated' renders both radars (slow)
scene: lab
seeds: [0, 1, 2]
fixed:
  mission.passes: 2
  mission.leg_m: 1.5
  mission.end_hold_s: 0.5
vary:
  mission.speed_m_s: [0.2, 0.35, 0.5, 0.65, 0.8]
deadline_s: 600           # per run, wall clock; then the run is killed and recorded as timed out
max_rtf: 4.0
figures:
  - sar.acceptance_rate
  - sar.settled_acceptance_rate
  - odometry.velocity_mae_m_s
  - stability.horizontal_rms_m
bands:
  - {axis: mission.speed_m_s, low: 0.30, high: 0.70, label: "gate |v_y| window 0.30-0.70 m/s"}
