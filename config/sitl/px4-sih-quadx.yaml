# quadctl configuration for PX4 SITL's SIH quadrotor (PX4 1.15, airframe 10040_sihsim_quadx),
# derived from the simulator's own code: src/modules/simulation/simulator_sih/sih.cpp
# (generate_force_and_torques, read_motors) and sih_params.c (the SIH_* defaults below).
#
#   per motor i, command u_i in 0..1 (PX4's actuator output), first-order lag SIH_T_TAU 0.05 s:
#   thrust  T = SIH_T_MAX * sum(u_i),                              SIH_T_MAX 5 N
#   roll    L = SIH_L_ROLL  * SIH_T_MAX * (-u0 + u1 + u2 - u3),    SIH_L_ROLL 0.2 m
#   pitch   M = SIH_L_PITCH * SIH_T_MAX * (+u0 - u1 + u2 - u3),    SIH_L_PITCH 0.2 m
#   yaw     N = SIH_Q_MAX * (+u0 + u1 - u2 - u3)  (FRD),           SIH_Q_MAX 0.1 N m
#   so motor 1 front-right, 2 back-left (both turn CCW: their reaction yaws the nose right),
#   3 front-left, 4 back-right (CW): PX4's and ArduPilot's Quad-X, 0.2 m along each axis;
#   drag -SIH_KDV * v, SIH_KDV 1 N/(m/s).
#
# PX4 has no per-motor MAVLink path: this vehicle flies `px4-offboard` (attitude targets).
# Its thrust map is written in "pulse widths" of a 1000..2000 us output, u = (pw - 1000)/1000,
# which is how the attitude-target profile's throttle map (core.attitude_target) reads it:
# thrust setpoint 0..1 = u with THR_MDL_FAC 0. Flown with `quadctl demo --sitl --autopilot px4`.

vehicle:
  mass_kg: 1.0                      # SIH_MASS
  inertia_kg_m2: [0.025, 0.025, 0.030]  # SIH_IXX, SIH_IYY, SIH_IZZ
  arm_length_m: 0.28284             # motor at (0.2, 0.2) m: SIH_L_ROLL, SIH_L_PITCH
  rotor_inertia_kg_m2: 0.0          # SIH models no rotor gyroscopic torque
  thrust_factor_n_s2: 1.0e-5        # unused with rotor_inertia 0
  reaction_torque_slope_n_per_n_m: 50.0  # eq. 83: f = 50 tau, tau = SIH_Q_MAX / SIH_T_MAX * f
  reaction_torque_offset_n: 0.0
  pwm_poly_us:                      # eq. 82: pw = 1000 + 1000 f / SIH_T_MAX (linear)
    a2: 0.0
    a1: 200.0
    a0: 1000.0
  pwm_min_us: 1000                  # u = 0
  pwm_max_us: 2000                  # u = 1: SIH_T_MAX, 5 N per motor
  gravity_m_s2: 9.80665             # SIH: LatLonAlt::Wgs84::gravity near the equator's 9.78-9.83
  frame: x                          # ArduPilot's Quad-X numbering = SIH's u0..u3 (see above)
  output_channels: [1, 2, 3, 4]     # PWM_MAIN_FUNC1..4 = Motor1..4 (PX4 drives them itself)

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

attitude_target_gains:              # the position gains the attitude-target profiles fly with, over
                                    # `gains` (their autopilot's attitude loop is slower than the SMC);
                                    # tuned on the in-process paper scenario with its inner loop
  ardupilot-guided: {}              # ArduCopter's defaults (ATC_ANG_P 4.5, rate FF taken): `gains` as is
  px4-offboard:                     # PX4's defaults (MC_ROLL_P 6.5, roll/pitch rate FF dropped)
    k2: [4.0, 4.0, 8.0]             # 1/s: SIH's 50 ms motors under PX4's loops: horizontal 10
                                    # oscillates (42 cm RMS), 8 flies 1.5-1.6 cm, 6 0.8-1.4, 4 1.5
                                    # (40 s circles on PX4 SIH): 4 keeps 2.5x of margin
    l_pos: [10.0, 10.0, 10.0]       # 1/s: SIH's EKF velocity is noisy; 50/s passes it into U1
    cmd_filter_bw_rad_s: 20.0

loop:
  rate_hz: 250                      # paper scenario's control rate

sim:
  rate_hz: 1000                     # RK4 plant rate
  motor_time_constant_s: 0.05       # SIH_T_TAU
  drag_n_per_m_s: 1.0               # SIH_KDV

daemon:                             # `quadctl run`
  link:
    url: udpin:0.0.0.0:14540        # PX4 SITL's onboard link
    profile: px4-offboard           # attitude and thrust targets in OFFBOARD
    system_id: 1                    # PX4's MAV_SYS_ID: PX4 takes a companion's heartbeat from its own id
    component_id: 191               # MAV_COMP_ID_ONBOARD_COMPUTER
    telemetry_rate_hz: 250          # ATTITUDE and LOCAL_POSITION_NED (ArduPilot caps near 250 Hz)
    heartbeat_rate_hz: 4            # asked of the autopilot (it beats at 1 Hz unless asked; 1 = don't ask)
    signing_key_file: null          # path to a 32-byte key (mode 600) to require MAVLink 2 signing
  failsafe:
    telemetry_timeout_s: 0.1        # newest attitude or position older than this
    telemetry_min_rate_hz: 50       # a stream slower than this over the last second
    heartbeat_timeout_s: 5.0        # autopilot heartbeat gap: 19 lost beats in a row at 4 Hz, 4 at 1 Hz
    tilt_max_deg: 60                # beyond this the vehicle is lost: cut
    land_timeout_s: 20              # a landing not on the ground by then cuts the motors
    # handover: quadctl goes silent and the autopilot's failover lands on its own sensors
    # (config/ardupilot/scripts/quadctl_failover.lua; PX4's COM_OBL_RC_ACT). land: quadctl lands,
    # blind on fixed thrust without telemetry. hold | land | handover | cut
    on_telemetry_loss: handover
    on_heartbeat_loss: handover
    on_geofence: land
    fence_cut_margin_m: null       # beyond the fence by more than this (m): cut (a hard fence).
                                    # null: a vehicle drifting while it lands keeps landing, where it is;
                                    # land_timeout_s is the backstop
    on_tilt: cut
    on_stop_request: land           # SIGTERM/SIGINT while flying
    # The loop watches itself: over the last second fewer ticks than this fraction of loop.rate_hz,
    # or most of them over half a period late, is a starved loop (a busy or throttled computer).
    loop_min_rate_fraction: 0.7     # 0 = off. One 60 ms stall a second still passes (94 %)
    on_loop_starved: handover       # a companion that cannot keep its rate leaves it to the autopilot
  flight:
    idle_pwm_us: 1100               # armed on the ground; must not lift (checked)
    takeoff_alt_m: 1.0
    climb_speed_m_s: 0.5
    descent_speed_m_s: 0.4
    max_speed_m_s: 2.0
    fence_min_m: [-3.0, -3.0, -0.5] # z-up box (x east, y north, z up) around the take-off point,
    fence_max_m: [3.0, 3.0, 2.5]    # as trajectories are: where the vehicle rested when it armed
  socket_path: /run/quadctl/control.sock
  socket_group: quadctl             # members may command the daemon; null = service user only
  log_dir: /var/log/quadctl
  log_required: true                # refuse to arm without a writable log
  audit: refuse                     # the autopilot's parameters against the profile, before every arm:
                                    # refuse to arm on a mismatch | warn (log it and arm)
  live:                             # the live view: the flight log's channels served to Foxglove
    enabled: false                  # needs foxglove-sdk (the `live` extra); never stops a flight
    host: 127.0.0.1                 # this computer only; the companion's field-network address
                                    # (or 0.0.0.0) to watch from a laptop: no password on it
    port: 8765                      # Foxglove's default (Open connection > Foxglove WebSocket)
    tick_rate_hz: 50                # ticks served a second (3D pose, plots); events all, link 1 Hz
