# An external leader (a pilot or another program flies it; we only watch it) and three
# followers holding the DES diamond (seed 001) in the leader's own frame: the slots turn
# with the heading it reports, as ArduCopter's FOLLOW mode turns its offsets with the
# leader's heading. Followers at (-10, -10), (-10, +10) and (-20, 0) m forward/right of the
# leader: the diamond of spacing 10 m. While the leader's data is lost it is predicted
# from its own motion (the leader model of seed 001) and the ladder waits 15 s before the
# formation holds. bench/follow_compare.py flies it on ArduCopter SITL behind a scripted
# leader. Frames: NED about the mission origin; 10 m up; the leader starts facing North.
schema_version: 1
name: follow_external
description: DES diamond behind an external leader, turning with its heading (FOLLOW's job).
vehicles:
  - id: 1
    initial: {position_ned_m: [0.0, 0.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
    limits: {max_speed_m_s: 12.0}
  - id: 2
    initial: {position_ned_m: [-20.0, 0.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
    limits: {max_speed_m_s: 12.0}
  - id: 3
    initial: {position_ned_m: [-10.0, 10.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
    limits: {max_speed_m_s: 12.0}
  - id: 4
    initial: {position_ned_m: [-10.0, -10.0, -10.0], yaw_deg: 0}
    model: {kind: first_order, tau_s: [0.2, 0.2, 0.2]}
    limits: {max_speed_m_s: 12.0}
leader:
  vehicle_id: 1
  external: true
  # flown by its pilot; offline (`simulate`) this stands in for the pilot: the bench's
  # first two legs, 3 m/s North, then a sudden turn East
  profile:
    kind: stages
    stages:
      - {until_s: 10.0, velocity_ned_m_s: [0.0, 0.0, 0.0]}
      - {until_s: 50.0, velocity_ned_m_s: [3.0, 0.0, 0.0]}
      - {until_s: 120.0, velocity_ned_m_s: [0.0, 3.0, 0.0]}
      - {until_s: null, velocity_ned_m_s: [0.0, 0.0, 0.0]}
formation:
  law: des_follower
  shape: {name: diamond, spacing_m: 10.0}
  frame: heading
  # a leader at 5 m/s on a turn needs more than the paper's 3 m/s of (B9)
  v_max_m_s: [10.0, 10.0]
  d_max_m: [20.0, 20.0]
failsafe:
  # 3 s: four SITL instances at 5x and our loop on 2 cores (0.6 wall s of stall at 5x)
  stall_margin_s: 3.0
  per_vehicle:
    1: {hold_after_s: 15.0, final_after_s: 30.0}
timing:
  law_period_s: 0.02
  duration_s: 420.0  # the bench's legs take ~320 s after the formation is formed
  formation_tolerance_m: 0.5
flight:
  speedup: 5.0
