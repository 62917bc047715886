# B-T1 of laws.md: the DES triangle on a straight line (Bastourous et al., ICMRE 2020, Fig. 3).
# The leader flies V_L = [1, 1] m/s NED ("1 m/s along x and y", read per axis, B7) from the
# paper's take-off table (X = North, Y = East); followers hold the line/triangle setpoints
# SP1 = (10, 0), SP2 = (10, -10), SP3 = (10, 10): the leader's position relative to each
# follower, follower body FRD [m]. Altitude 10 m is down = -10; all yaws 0 deg.
schema_version: 1
name: des_triangle_line
description: DES leader-follower triangle behind a leader flying a straight line at [1, 1] m/s (B-T1).
vehicles:
  - id: 1
    initial: {position_ned_m: [-82.0, -82.0, -10.0], velocity_ned_m_s: [1.0, 1.0, 0.0], yaw_deg: 0}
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
      - velocity_ned_m_s: [1.0, 1.0, 0.0]
formation:
  law: des_follower
  setpoints_body_m:
    2: [10.0, 0.0]
    3: [10.0, -10.0]
    4: [10.0, 10.0]
timing:
  law_period_s: 0.01
  duration_s: 120.0
  formation_tolerance_m: 0.05
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 10.0, 30.0, 60.0, 120.0]
