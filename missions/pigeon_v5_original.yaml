# D-T2 of laws.md §1.7 (Deng et al. 2024, claim "enhanced keeps symmetry, original does
# not"): the Qiu 2015 baseline (N_3 = {1, 2}, ln potential also for UAVs 2 and 3 with
# d21 = d31 = d, d32 = 2 d sin(theta)); otherwise identical to pigeon_v5.yaml (D-T1).
# Pass band: asymmetry a(50 s) >= 1 m and >= 10x the enhanced law's.
#
# Paper frame (x East, y North, z Up) -> NED: position_ned_m = [y, x, -z]. Table II:
# x = 0, y = [0, 7.5, -7.5, 15, -15] m, z = 0; the leader starts at u = 3 m/s East, the
# followers at rest (Pi lifts them to u = 1 m/s). Limits (D3; laws.md §1.5, D6):
# u (East) in [1, 5], |v| (North) <= 0.35, w (Up) in [-0.4, 0.4] m/s, psi_max = 0.5 rad
# about East. Models (D2): first-order lag, tau = 1 s per axis. Leader (D7): F^1 = 0 until
# 50 s, a sine acceleration of amplitude 1 m/s^2 and period 100 s (sin(pi t/50), t absolute)
# until 150 s, then 0; flown as v_sp = V + tau F (D5, m = 1). T_s = 0.5 s; the models
# integrate the held setpoint exactly (zero-order hold), the fine-step limit of §1.4.
# Slots (D6): d = 7.5 m, theta = 150 deg, sigma_2 = -1 / sigma_3 = +1 (no crossing).
# Gains: paper K_p = 30, K_v = 0.1, K_h = 0.5, K_1 = K_2 = 1, w_L = 1; zeta_xy = 4/d^2
# (null below), zeta_z = 1. formation_tolerance_m = 0.1 d.
schema_version: 1
name: pigeon_v5_original
description: DENG original (Qiu 2015) baseline law, heave manoeuvre (D-T2)
vehicles:
  - id: 1
    initial: {position_ned_m: [0.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 3.0, 0.0], yaw_deg: 90.0}
    model: {kind: first_order, tau_s: [1.0, 1.0, 1.0]}
    limits:
      vel_min_ned_m_s: [-0.35, 1.0, -0.4]
      vel_max_ned_m_s: [0.35, 5.0, 0.4]
      max_sideslip_rad: 0.5
      forward_axis: east
  - id: 2
    initial: {position_ned_m: [7.5, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0], yaw_deg: 90.0}
    model: {kind: first_order, tau_s: [1.0, 1.0, 1.0]}
    limits:
      vel_min_ned_m_s: [-0.35, 1.0, -0.4]
      vel_max_ned_m_s: [0.35, 5.0, 0.4]
      max_sideslip_rad: 0.5
      forward_axis: east
  - id: 3
    initial: {position_ned_m: [-7.5, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0], yaw_deg: 90.0}
    model: {kind: first_order, tau_s: [1.0, 1.0, 1.0]}
    limits:
      vel_min_ned_m_s: [-0.35, 1.0, -0.4]
      vel_max_ned_m_s: [0.35, 5.0, 0.4]
      max_sideslip_rad: 0.5
      forward_axis: east
  - id: 4
    initial: {position_ned_m: [15.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0], yaw_deg: 90.0}
    model: {kind: first_order, tau_s: [1.0, 1.0, 1.0]}
    limits:
      vel_min_ned_m_s: [-0.35, 1.0, -0.4]
      vel_max_ned_m_s: [0.35, 5.0, 0.4]
      max_sideslip_rad: 0.5
      forward_axis: east
  - id: 5
    initial: {position_ned_m: [-15.0, 0.0, 0.0], velocity_ned_m_s: [0.0, 0.0, 0.0], yaw_deg: 90.0}
    model: {kind: first_order, tau_s: [1.0, 1.0, 1.0]}
    limits:
      vel_min_ned_m_s: [-0.35, 1.0, -0.4]
      vel_max_ned_m_s: [0.35, 5.0, 0.4]
      max_sideslip_rad: 0.5
      forward_axis: east
leader:
  vehicle_id: 1
  profile:
    kind: stages
    stages:
      - {until_s: 50.0, accel_ned_m_s2: [0.0, 0.0, 0.0]}
      - until_s: 150.0
        accel_sine: {amplitude_ned_m_s2: [0.0, 0.0, -1.0], period_s: 100.0}  # paper F^1_z = sin(pi t/50) Up = -Down
      - {until_s: null, accel_ned_m_s2: [0.0, 0.0, 0.0]}
formation:
  law: pigeon_apf
  variant: original
  slots: {spacing_m: 7.5, angle_deg: 150.0, literal_sides: false}
  gains:
    {k_p: 30.0, k_v: 0.1, k_h: 0.5, k_1: 1.0, k_2: 1.0, w_leader: 1.0, zeta_xy_1_m2: null,
     zeta_z: 1.0, mass_kg: 1.0, min_distance_m: 0.1}
timing:
  law_period_s: 0.5
  integration_step_s: 0.5
  duration_s: 300.0
  formation_tolerance_m: 0.75

# fly: the paper frame is about z = 0; fly it 30 m above the ground (its leader descends ~20 m).
flight:
  frame_height_m: 30.0
  speedup: 10.0
