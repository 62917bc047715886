# A law change in flight: five vehicles behind a leader flying East at 3 m/s hold the
# pigeon V en route (DENG, seed 000: the hierarchical V it was written for, each follower
# on its superiors' potential), change to a DES column behind the leader (seed 001: the
# law that keeps a formation behind a real leader vehicle, and through lost data, with
# slots it is given), then back to the V. Transitions are flown by the law with slots
# (DES): out of the V it starts at the V's slots; into the V it flies to them, and the
# pigeon hierarchy is then re-derived from the slot assignment. The V turns with the
# leader's course, so the DES phase does too (formation.frame: course).
# Frames: NED about the mission origin; 10 m up.
schema_version: 2
name: v_then_column
description: Pigeon V en route, DES column behind the leader, V again (a law change in flight).
vehicles:
  - id: 1
    initial: {position_ned_m: [0, 0, -10.0], velocity_ned_m_s: [0.0, 3.0, 0.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.5, 0.5, 0.5]}
    limits: {max_speed_m_s: 6.0}
  - id: 2
    initial: {position_ned_m: [7.5, -6, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.5, 0.5, 0.5]}
    limits: {max_speed_m_s: 6.0}
  - id: 3
    initial: {position_ned_m: [-7.5, -6, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.5, 0.5, 0.5]}
    limits: {max_speed_m_s: 6.0}
  - id: 4
    initial: {position_ned_m: [15, -12, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.5, 0.5, 0.5]}
    limits: {max_speed_m_s: 6.0}
  - id: 5
    initial: {position_ned_m: [-15, -12, -10.0], yaw_deg: 90}
    model: {kind: first_order, tau_s: [0.5, 0.5, 0.5]}
    limits: {max_speed_m_s: 6.0}
leader:
  vehicle_id: 1
  profile:
    kind: stages
    stages:
      - {velocity_ned_m_s: [0.0, 3.0, 0.0]}
formation:
  law: pigeon_apf
  slots: {spacing_m: 7.5, angle_deg: 150.0}
phases:
  - name: v en route
    end: {formed_for_s: 10.0, timeout_s: 90.0}
  - name: column
    formation:
      law: des_follower
      frame: course
      shape: {name: column, spacing_m: 8.0}
    end: {after_s: 60.0}
  - name: v again
    formation:
      law: pigeon_apf
      slots: {spacing_m: 7.5, angle_deg: 150.0}
transition: {max_speed_m_s: 2.0, max_accel_m_s2: 0.5}
safety: {min_separation_m: 2.0}
timing:
  law_period_s: 0.05
  duration_s: 240.0
  formation_tolerance_m: 0.5
outputs:
  timeseries_period_s: 0.1
  snapshot_times_s: [0.0, 60.0, 120.0, 240.0]
