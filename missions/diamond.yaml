# B-T2 of laws.md: the DES diamond on a circle (Bastourous et al., ICMRE 2020, Fig. 2).
# Leader flies a 90 m circle at 1 m/s, counter-clockwise on the map, centre (-5, 0).
# Three followers hold the diamond SP1=(20,0), SP2=(10,-10), SP3=(10,10) with yaw 90 deg.
# Frames: NED about the mission origin; altitude 10 m is down = -10.
schema_version: 1
name: diamond
description: DES leader-follower diamond on a 90 m circle (B-T2); the README quick start.
vehicles:
  - id: 1
    initial: {position_ned_m: [-95.0, 0.0, -10.0], velocity_ned_m_s: [0.0, 1.0, 0.0], yaw_deg: 90}
    model: {kind: perfect}
  - id: 2
    initial: {position_ned_m: [-95.0, -25.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 3
    initial: {position_ned_m: [-110.0, -15.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 4
    initial: {position_ned_m: [-80.0, -15.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
leader:
  vehicle_id: 1
  profile: {kind: circle, center_ne_m: [-5.0, 0.0], radius_m: 90.0, speed_m_s: 1.0, direction: ccw}
formation:
  law: des_follower
  shape: {name: diamond, spacing_m: 10.0}
timing:
  law_period_s: 0.01
  duration_s: 120.0
  formation_tolerance_m: 0.05
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 10.0, 20.0, 40.0, 120.0]

# fly: the README quick start (about a minute of wall time with take-off and landing).
flight:
  speedup: 4.0
