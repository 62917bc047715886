# B-T3 (f) of laws.md: des_commloss.yaml with camera noise. DES triangle on a line with the
# leader link lost from 400 s to 800 s (Bastourous et al., ICMRE 2020, Figs 4-5). The leader
# flies [0.3, 0.3] m/s NED, [0.4, 0.4] from 200 s and [0.3, 0.3] again from 600 s. During the
# loss each follower estimates the leader velocity with its first-order leader model; the
# camera keeps measuring, with white noise per law sample on range (0.05 m) and bearing
# (0.5 deg).
schema_version: 1
name: des_commloss_noise
description: B-T3 with camera noise, sigma_d = 0.05 m and sigma_theta = 0.5 deg, white per sample (B-T3 f).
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
  noise: {seed: 7, range_sigma_m: 0.05, bearing_sigma_deg: 0.5}
timing:
  law_period_s: 0.01
  duration_s: 800.0
  formation_tolerance_m: 0.05
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 200.0, 400.0, 600.0, 800.0]
