# quadctl configuration: the paper's S500 quadrotor ('+' layout, eq. 3).
#
# Values marked "placeholder" were lost with the paper's Tables 1 and 2 (the text
# extraction dropped them); replace them with your own identification
# (`quadctl identify` for the motor maps, a pendulum or CAD model for the inertia).

vehicle:
  mass_kg: 1.3                      # placeholder (Table 1 lost): S500 frame + 4 motors + 3S pack
  inertia_kg_m2: [0.0115, 0.0115, 0.021]  # placeholder (Table 1 lost): 0.8 kg core + 4 x 0.07 kg at 0.225 m
  arm_length_m: 0.225               # h, paper Sec. VII
  rotor_inertia_kg_m2: 3.357e-5     # J_r, paper Sec. VII
  thrust_factor_n_s2: 1.0e-5        # b in f = b w^2, N/(rad/s)^2; placeholder (gyroscopic term only)
  reaction_torque_slope_n_per_n_m: 72.17  # eq. 83: f = 72.17 tau - 0.047
  reaction_torque_offset_n: -0.047  # eq. 83
  pwm_poly_us:                      # eq. 82: PW = a2 f^2 + a1 f + a0 (f in N, PW in us)
    a2: -13.0701
    a1: 227.6249
    a0: 1036.3
  pwm_min_us: 1000                  # motor stop (below a0 = zero thrust)
  pwm_max_us: 2000                  # usual ESC calibration top; gives f_max = 7.26 N per motor
  gravity_m_s2: 9.81                # paper Sec. VII
  frame: plus                       # plus (paper's eq. 3 numbering), x (ArduPilot Quad-X), or custom
  output_channels: [1, 2, 3, 4]     # RC/servo channel of motor 1..4

gains:                              # placeholders (Table 2 lost): tuned on the in-process paper scenario
  k1: [2.0, 2.0, 2.0]               # 1/s
  k2: [12.0, 12.0, 12.0]            # 1/s
  k3: [10.0, 10.0, 6.0]             # 1/s
  k4: [15.0, 15.0, 8.0]             # 1/s
  a_smc: [0.3, 0.3, 0.3]            # rad/s^2
  boundary_layer: [0.3, 0.3, 0.3]   # rad/s
  l_pos: [50.0, 50.0, 50.0]         # 1/s
  l_att: [20.0, 20.0, 10.0]         # 1/s
  cmd_filter_bw_rad_s: 40.0
  tilt_max_deg: 45.0                # the paper gust alone needs ~34° (5.7 m/s² sideways, 1.5 up)
  min_vertical_thrust_n: 2.5        # about 0.2 m g: U_z never commanded below this

loop:
  rate_hz: 250                      # paper scenario's control rate

sim:
  rate_hz: 1000                     # RK4 plant rate
  motor_time_constant_s: 0.0        # first-order motor lag; 0 = ideal motors
  drag_n_per_m_s: 0.3               # linear drag against the air-relative velocity (wind models)
