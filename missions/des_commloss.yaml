# B-T3 of laws.md: DES triangle on a line with the leader link lost from 400 s to 800 s
# (Bastourous et al., ICMRE 2020, Figs 4-5). The leader flies [0.3, 0.3] m/s NED, speeds up
# to [0.4, 0.4] at 200 s and slows back to [0.3, 0.3] at 600 s. During the loss each follower
# estimates the leader velocity with its first-order leader model (B12-B17); the camera keeps
# measuring. Take-off table and setpoints as B-T1 (des_triangle_line.yaml).
# Ablations: set formation.estimator to 'off' (no estimate) or 'hold_last', or 'kalman' for
# the DES-vs-Kalman comparison; des_commloss_noise.yaml adds camera noise.
schema_version: 1
name: des_commloss
description: DES triangle on a line, three-speed leader, leader link lost 400-800 s (B-T3).
vehicles:
  - id: 1
    initial: {position_ned_m: [-82.0, -82.0, -10.0], velocity_ned_m_s: [0.3, 0.3, 0.0], yaw_deg: 0}
    model: {kind: perfect}
  - id: 2
    initial: {position_ned_m: [-90.0, -82.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 3
    initial: {position_ned_m: [-90.0, -74.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 4
    initial: {position_ned_m: [-90.0, -90.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
leader:
  vehicle_id: 1
  profile:
    kind: stages
    stages:
      - {until_s: 200.0, velocity_ned_m_s: [0.3, 0.3, 0.0]}
      - {until_s: 600.0, velocity_ned_m_s: [0.4, 0.4, 0.0]}
      - {velocity_ned_m_s: [0.3, 0.3, 0.0]}
formation:
  law: des_follower
  setpoints_body_m:
    2: [10.0, 0.0]
    3: [10.0, -10.0]
    4: [10.0, 10.0]
  estimator: leader_model
faults:
  comm_loss:
    - {source: leader, to: all, start_s: 400.0, end_s: 800.0}
timing:
  law_period_s: 0.01
  duration_s: 800.0
  formation_tolerance_m: 0.05
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 200.0, 400.0, 600.0, 800.0]
