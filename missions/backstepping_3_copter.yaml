# Z-T1 (missions/backstepping_3.yaml) at quadcopter scale, for real ArduCopter / PX4 SITL.
# As written Z-T1 is beyond a quadcopter: its virtual leader flies 12 m/s and its transients
# command ~130 m/s (the paper's plant is an unbounded point mass), where the SITL quads top
# out near 11 m/s (about 30 deg of lean); unbounded, it flew two real ArduCopters into the
# ground at 15 m/s. Here every speed and acceleration is halved (leader 6 m/s, 0.1 m/s^2;
# initial 5-7 m/s), which keeps the turn and pull-up rates (a / v); the initial position
# errors are a tenth of the paper's (4-6 m, not 40-60 m), because the law answers a 54 m
# error with 108 m/s (alpha 2 1/s), and bounded to 10 m/s the consensus transient of the
# paper's errors had not settled after 20 s (44 m offline). Offsets and graph as written; setpoints bounded to 10 m/s (3 m/s vertically,
# 5 m/s^2), and a geofence keeps every vehicle 5 m above the ground (the mission frame is
# 30 m up). The gains are slower (alpha 0.5, lambda 1 1/s, the model's tau 0.5 s): a real
# ArduCopter answers a velocity step in ~0.9 s (63 %), and against that the paper's alpha 2 /
# tau 0.1 s inversion oscillated (30-50 m at 15-20 s on ArduCopter SITL; alpha 1: 2.4 m);
# these fly it to 0.85 m there (0.27 m offline at 20 s, not settled: 'formed' is not reached).
# It is not a paper scenario: its band is the flown one (README, tests/real_sitl).
schema_version: 1
name: backstepping_3_copter
description: ZHANG Z-T1 at quadcopter scale (speeds and accelerations halved, bounded setpoints, geofence).
vehicles:
  - id: 1
    initial: {position_ned_m: [-4.0, 3.5, 1.0], speed_m_s: 5.0, course_rad: 0.3, flight_path_rad: 0.0}
    model: {kind: point_mass_3dof, tau_speed_s: 0.5, tau_flight_path_s: 0.5, tau_course_s: 0.5}
    limits: {max_speed_m_s: 10.0, vel_min_ned_m_s: [null, null, -3.0], vel_max_ned_m_s: [null, null, 3.0], max_accel_m_s2: 5.0}
  - id: 2
    initial: {position_ned_m: [-25.0, -23.0, -1.5], speed_m_s: 7.0, course_rad: -0.4, flight_path_rad: 0.05}
    model: {kind: point_mass_3dof, tau_speed_s: 0.5, tau_flight_path_s: 0.5, tau_course_s: 0.5}
    limits: {max_speed_m_s: 10.0, vel_min_ned_m_s: [null, null, -3.0], vel_max_ned_m_s: [null, null, 3.0], max_accel_m_s2: 5.0}
  - id: 3
    initial: {position_ned_m: [-19.5, 24.0, -0.5], speed_m_s: 5.5, course_rad: 0.5, flight_path_rad: -0.05}
    model: {kind: point_mass_3dof, tau_speed_s: 0.5, tau_flight_path_s: 0.5, tau_course_s: 0.5}
    limits: {max_speed_m_s: 10.0, vel_min_ned_m_s: [null, null, -3.0], vel_max_ned_m_s: [null, null, 3.0], max_accel_m_s2: 5.0}
leader:
  virtual:
    position_ned_m: [0.0, 0.0, 0.0]
    speed_m_s: 6.0
    course_rad: 0.0
    flight_path_rad: 0.0
    tangential_accel_m_s2: 0.0
    course_accel_m_s2: 0.1
    flight_path_accel_m_s2: 0.1
formation:
  law: backstepping
  offsets_ned_m:
    1: [0.0, 0.0, 0.0]
    2: [-20.0, -20.0, 0.0]
    3: [-20.0, 20.0, 0.0]
  graph: {kind: complete, pinned: [1]}
  alpha_1_s: 0.5
  lambda_speed_1_s: 1.0
  lambda_flight_path_1_s: 1.0
  lambda_course_1_s: 1.0
  feedforward: true
  inner_loop: backstepping
  model_tau_s: [0.5, 0.5, 0.5]
timing:
  stream_rate_hz: 50.0  # half the paper mission's: the leader is half as fast
  law_period_s: 0.01
  integration_step_s: 0.01
  duration_s: 20.0
  formation_tolerance_m: 0.2
safety:
  geofence: {radius_m: 2000.0, min_alt_m: -25.0, max_alt_m: 70.0}
outputs:
  timeseries_period_s: 0.05
  snapshot_times_s: [0.0, 1.0, 3.0, 10.0, 20.0]

# fly: initial altitudes reach -10 m (paper frame); fly the frame 30 m above the ground.
flight:
  frame_height_m: 30.0
  speedup: 2.0
  # the law's 10 ms sample needs setpoints faster than 20 Hz on the wire (see timing)
  telemetry_rate_hz: 50.0
