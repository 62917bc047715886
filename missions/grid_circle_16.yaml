# Phases about a virtual leader: 16 vehicles in a 4 x 4 grid, then a 30 m ring, then the grid
# again (a drone-show style change of shape). Why back-stepping (seed 002): it is the paper
# law that tracks a virtual leader over a communication graph, and its offsets Delta_i are
# what a phase changes (with their rate fed forward in (Z5) while they move); DES and the
# pigeon APF need a leader vehicle. Between phases the slots are re-assigned by least total
# squared travel and flown as synchronised straight lines (CAPT, 2 m/s and 0.5 m/s^2 relative
# to the leader); the shield (2 m) stays on underneath. Quadcopter-scale gains as in
# backstepping_3_copter (alpha 0.5 1/s; a 'lead' inner loop for first-order vehicles).
# Frames: NED about the mission origin; the virtual leader flies North at 1 m/s, 10 m up.
schema_version: 2
name: grid_circle_16
description: Sixteen vehicles about a virtual leader - 4x4 grid, ring, grid (back-stepping, three phases).
vehicles:
  - id: 1
    initial: {position_ned_m: [-9.0, -13.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 2
    initial: {position_ned_m: [-8.0, -3.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 3
    initial: {position_ned_m: [-7.0, 3.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 4
    initial: {position_ned_m: [-8.5, 13.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 5
    initial: {position_ned_m: [-15.5, -12.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 6
    initial: {position_ned_m: [-17.0, -5.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 7
    initial: {position_ned_m: [-16.0, 4.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 8
    initial: {position_ned_m: [-15.0, 11.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 9
    initial: {position_ned_m: [-24.5, -11.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 10
    initial: {position_ned_m: [-23.5, -4.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 11
    initial: {position_ned_m: [-25.0, 3.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 12
    initial: {position_ned_m: [-24.0, 12.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 13
    initial: {position_ned_m: [-31.0, -12.5, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 14
    initial: {position_ned_m: [-32.5, -3.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 15
    initial: {position_ned_m: [-31.5, 4.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
  - id: 16
    initial: {position_ned_m: [-33.0, 11.0, -10.0], velocity_ned_m_s: [1.0, 0.0, 0.0]}
    model: {kind: first_order, tau_s: [0.3, 0.3, 0.3]}
    limits: {max_speed_m_s: 6.0, max_accel_m_s2: 3.0}
leader:
  virtual: {position_ned_m: [0.0, 0.0, -10.0], speed_m_s: 1.0, course_rad: 0.0}
formation:
  law: backstepping
  shape: {name: grid, spacing_m: 8.0}
  graph: {kind: complete, pinned: [1, 6, 11, 16]}
  alpha_1_s: 0.5
  inner_loop: lead
  tau_ap_s: 0.3
phases:
  - name: grid
    end: {formed_for_s: 10.0, timeout_s: 60.0}
  - name: ring
    shape: {name: circle, spacing_m: 30.0}
    end: {formed_for_s: 10.0, timeout_s: 90.0}
  - name: grid again
transition: {max_speed_m_s: 2.0, max_accel_m_s2: 0.5}
safety: {min_separation_m: 2.0}  # the shield underneath, and the transitions' planned separation
timing:
  law_period_s: 0.02
  duration_s: 180.0
  formation_tolerance_m: 0.2
outputs:
  timeseries_period_s: 0.2
  snapshot_times_s: [0.0, 30.0, 60.0, 100.0, 180.0]

flight:
  speedup: 2.0
