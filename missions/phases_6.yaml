# Phases behind a flying leader: 5 DES followers hold a column, change to a V, then to a
# line abreast, and land. Why DES (seed 001) in every phase: it is the paper law that flies
# behind a real leader vehicle (the pigeon V is derived from its hierarchy, not given, and
# back-stepping tracks a virtual leader); its slots p_SP,i are exactly what a phase
# changes. Between phases the slots are re-assigned by least total squared travel and
# flown in the leader's frame as synchronised straight lines (CAPT), 2 m/s and 0.5 m/s^2
# relative to the leader; the shield (2 m) stays on underneath.
# Frames: NED about the mission origin; the leader flies East at 1.5 m/s, 10 m up.
schema_version: 2
name: phases_6
description: Six vehicles behind a flying leader - column, V, line abreast, land (DES, three phases).
vehicles:
  - id: 1
    initial: {position_ned_m: [0.0, 0.0, -10.0], velocity_ned_m_s: [0.0, 1.5, 0.0], yaw_deg: 90}
    model: {kind: perfect}
  - id: 2
    initial: {position_ned_m: [1.0, -9.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 3
    initial: {position_ned_m: [-1.0, -17.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 4
    initial: {position_ned_m: [1.0, -23.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 5
    initial: {position_ned_m: [-1.0, -33.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
  - id: 6
    initial: {position_ned_m: [0.0, -41.0, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
leader:
  vehicle_id: 1
  profile:
    kind: stages
    stages:
      - {velocity_ned_m_s: [0.0, 1.5, 0.0]}
formation:
  law: des_follower
  shape: {name: column, spacing_m: 8.0}
phases:
  - name: column
    end: {after_s: 60.0}
  - name: v
    shape: {name: v, spacing_m: 8.0, v_half_angle_deg: 45.0}
    end: {formed_for_s: 10.0, timeout_s: 120.0}
  - name: line abreast
    shape: {name: line_abreast, spacing_m: 8.0}
transition: {max_speed_m_s: 2.0, max_accel_m_s2: 0.5}
safety: {min_separation_m: 2.0}  # the shield underneath, and the transitions' planned separation
timing:
  law_period_s: 0.01
  duration_s: 240.0
  formation_tolerance_m: 0.1
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 60.0, 120.0, 240.0]

flight:
  speedup: 4.0
