# Z-T3 of laws.md 3.6 (sensitivity, informational): the Z-T1 fleet with B = I (all UAVs
# receive the leader). L + B = 4I - 11^T has eigenvalues {1, 4, 4}, so the slowest mode
# decays at alpha * 1 = 2 1/s; the spec expects the 2% level within about 3 s.
# Here (Z9) asks for v_c < 0 (down to about -2.7 m/s) around t = 1.2-1.6 s; the law floors
# it at 0.01 m/s because a velocity-vector setpoint cannot carry a negative speed.
# Frames and timing as in backstepping_3.yaml (ICs (N, E, Up) -> NED [N, E, -Up]).
schema_version: 1
name: backstepping_3_pin_all
description: ZHANG Z-T3 (informational) - the Z-T1 fleet with every UAV pinned (B = I).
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
  graph: {kind: complete, pinned: [1, 2, 3]}
  alpha_1_s: 2.0
  lambda_speed_1_s: 2.0
  lambda_flight_path_1_s: 2.0
  lambda_course_1_s: 2.0
  feedforward: true
  inner_loop: backstepping
  model_tau_s: [0.1, 0.1, 0.1]
timing:
  stream_rate_hz: 100.0  # fly: 20 Hz holds leave a 0.07 m floor behind a 12 m/s leader
  law_period_s: 0.01
  integration_step_s: 0.01
  duration_s: 20.0
  formation_tolerance_m: 0.2
outputs:
  timeseries_period_s: 0.05
  snapshot_times_s: [0.0, 1.0, 3.0, 10.0, 20.0]

# fly: initial altitudes reach -10 m (paper frame); fly the frame 30 m above the ground.
flight:
  frame_height_m: 30.0
  speedup: 2.0
  # the law's 10 ms sample needs setpoints faster than 20 Hz on the wire (see timing)
  telemetry_rate_hz: 50.0
