# Z-T2 of laws.md 3.6 (ablation): the Z-T1 fleet with dp_r/dt dropped from (Z5), T = 40 s.
# Without the feed-forward the error is only bounded (the paper's remark): for a leader at
# constant speed it settles at delta_ss = -alpha^-1 (L+B)^-1 1 dp_r/dt, whose size is
# 12 m/s / 2 1/s * (3, 4, 4) = (18, 24, 24) m for UAVs 1, 2, 3.
# Frames and timing as in backstepping_3.yaml (ICs (N, E, Up) -> NED [N, E, -Up]).
schema_version: 1
name: backstepping_3_noff
description: ZHANG Z-T2 - the Z-T1 fleet without the leader-velocity feed-forward (bounded lag).
vehicles:
  - id: 1
    initial: {position_ned_m: [-40.0, 35.0, 10.0], speed_m_s: 10.0, course_rad: 0.3, flight_path_rad: 0.0}
    model: {kind: point_mass_3dof, tau_speed_s: 0.1, tau_flight_path_s: 0.1, tau_course_s: 0.1}
  - id: 2
    initial: {position_ned_m: [-70.0, -50.0, -15.0], speed_m_s: 14.0, course_rad: -0.4, flight_path_rad: 0.05}
    model: {kind: point_mass_3dof, tau_speed_s: 0.1, tau_flight_path_s: 0.1, tau_course_s: 0.1}
  - id: 3
    initial: {position_ned_m: [-15.0, 60.0, -5.0], speed_m_s: 11.0, course_rad: 0.5, flight_path_rad: -0.05}
    model: {kind: point_mass_3dof, tau_speed_s: 0.1, tau_flight_path_s: 0.1, tau_course_s: 0.1}
leader:
  virtual:
    position_ned_m: [0.0, 0.0, 0.0]
    speed_m_s: 12.0
    course_rad: 0.0
    flight_path_rad: 0.0
    tangential_accel_m_s2: 0.0
    course_accel_m_s2: 0.2
    flight_path_accel_m_s2: 0.2
formation:
  law: backstepping
  offsets_ned_m:
    1: [0.0, 0.0, 0.0]
    2: [-20.0, -20.0, 0.0]
    3: [-20.0, 20.0, 0.0]
  graph: {kind: complete, pinned: [1]}
  alpha_1_s: 2.0
  lambda_speed_1_s: 2.0
  lambda_flight_path_1_s: 2.0
  lambda_course_1_s: 2.0
  feedforward: false
  inner_loop: backstepping
  model_tau_s: [0.1, 0.1, 0.1]
timing:
  stream_rate_hz: 100.0  # fly: 20 Hz holds leave a 0.07 m floor behind a 12 m/s leader
  law_period_s: 0.01
  integration_step_s: 0.01
  duration_s: 40.0
  formation_tolerance_m: 0.2
outputs:
  timeseries_period_s: 0.05
  snapshot_times_s: [0.0, 5.0, 10.0, 20.0, 40.0]

# fly: initial altitudes reach -10 m (paper frame); fly the frame 30 m above the ground.
flight:
  frame_height_m: 30.0
  speedup: 2.0
  # the law's 10 ms sample needs setpoints faster than 20 Hz on the wire (see timing)
  telemetry_rate_hz: 50.0
