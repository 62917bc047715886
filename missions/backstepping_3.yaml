# Z-T1 of laws.md 3.6: ZHANG (Zhang, Lu, Xu, Feng, JSEE 2018, Figs 3-5), three UAVs track a
# virtual leader that turns and pulls up (a_chi = a_gamma = 0.2 m/s^2 from v_r(0) = 12 m/s).
# Complete bidirectional graph, only UAV1 pinned: eig(L+B) = {0.268, 3, 3.732}, so the
# slowest error mode decays at alpha * lambda_min = 0.536 1/s.
# Frames: the spec's initial conditions (laws.md 3.5) are (N, E, Up) relative to p_r(0) = 0;
# here they are NED, position_ned_m = [N, E, -Up]. Offsets have no vertical part.
# Timing: the law runs every 10 ms and its setpoint is held over one 10 ms RK4 step. The law
# inverts the model with the exact zero-order-hold gain T/(1 - exp(-T/tau)) of laws.md
# section 0 (BacksteppingParams.sample_time_s = law_period_s), which reproduces the spec's
# continuous-time prototype (Euler, dt <= 1 ms); the literal gain tau at 10 ms would not.
schema_version: 1
name: backstepping_3
description: ZHANG Z-T1 - virtual-leader (L+B) consensus with back-stepping guidance, 3 UAVs.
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
  # the law's 10 ms sample needs setpoints faster than 20 Hz on the wire (see timing), and
  # fresh velocities: the S1 mapping (setpoint = measured v + tau * a) with a velocity d old
  # falls short of the leader's acceleration by d / tau; at 50 Hz (d ~ 10-20 ms against tau
  # 0.1 s) the flown floor at 20 s was 0.013-0.021 m, at 100 Hz (the most fly asks for)
  # 0.012-0.014 m (band 0.02), and the 5-15 s decay rate 1.12-1.15x the expected one
  # (band 1.2x; 1.14-1.22x at 50 Hz)
  telemetry_rate_hz: 100.0
