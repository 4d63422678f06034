# quadctl configuration for ArduCopter SITL's default quadrotor (`arducopter --model quad`,
# the '+' frame), derived from the simulator's own code (ArduPilot master, 4.7.0-dev):
# libraries/SITL/SIM_Frame.cpp (Frame::init, the default `model`), SIM_Motor.cpp
# (Motor::setup_params, pwm_to_command, calc_thrust, calculate_forces).
#
#   SITL's default model: mass 3.0 kg, diagonal_size 0.35 m, hoverThrOut 0.39,
#   propExpo 0.65, pwmMin/pwmMax 1000/2000, spin_min/spin_max 0.15/0.95.
#   Per motor: command c = (pwm - 1150) / 800 clipped to [0, 1] (pwm_to_command);
#   thrust f = thrust_max/4 * ((1 - 0.65) c + 0.65 c^2) with thrust_max = m g / 0.39
#   (Frame::init sizes the motors so that the vehicle hovers at c = 0.39 on that curve),
#   i.e. f_max = 18.86 N per motor at c = 1 (1950 us); hover at c = 0.551, 1591 us.
#
# Flown with `quadctl demo --sitl ardupilot` and by tests/sitl/.

vehicle:
  mass_kg: 3.0                      # SIM_Frame.cpp default model: mass
  inertia_kg_m2: [0.02297, 0.02297, 0.04594]  # SIM_Motor.cpp setup_params: Ixx = Iyy = m/4 (d/2)^2,
                                    # Izz = m/2 (d/2)^2, d = diagonal_size 0.35 m
  arm_length_m: 0.35                # SIM_Motor.cpp calculate_forces: arm = (cos, sin)(angle) * diagonal_size
  rotor_inertia_kg_m2: 0.0          # SITL models no rotor gyroscopic torque
  thrust_factor_n_s2: 1.0e-5        # unused with rotor_inertia 0
  # eq. 83 (f = slope tau + offset): SIM_Motor.cpp's yaw torque is yaw_factor * c * radians(40) N m
  # per motor; against f(c) above, a least-squares line over c in 0.3..0.8 (the flight range)
  reaction_torque_slope_n_per_n_m: 28.77
  reaction_torque_offset_n: -3.453
  pwm_poly_us:                      # eq. 82 fitted to pwm = 1150 + 800 c(f) over c in 0.2..1
    a2: -0.975836                   # (f 2.4..18.9 N): within 15 us of SITL's curve there
    a1: 56.15598
    a0: 1226.559
  pwm_min_us: 1000                  # SITL pwmMin: a stopped motor
  pwm_max_us: 1950                  # pwmMin + spin_max (pwmMax - pwmMin): c = 1, full thrust
  gravity_m_s2: 9.80665             # GRAVITY_MSS (AP_Math/definitions.h)
  frame: custom                     # SIM_Frame.cpp quad_plus_motors (angle from the nose, clockwise):
  motors:                           # (x forward, y left; spin as AP_MotorsMatrix's yaw factor)
    - {x_m: 0.0, y_m: -0.35, spin: ccw}   # motor 1:  90 deg (right), YAW_FACTOR_CCW
    - {x_m: 0.0, y_m: 0.35, spin: ccw}    # motor 2: -90 deg (left),  YAW_FACTOR_CCW
    - {x_m: 0.35, y_m: 0.0, spin: cw}     # motor 3:   0 deg (front), YAW_FACTOR_CW
    - {x_m: -0.35, y_m: 0.0, spin: cw}    # motor 4: 180 deg (back),  YAW_FACTOR_CW
  output_channels: [9, 10, 11, 12]  # RC 9..12 -> SERVO1..4 (config/ardupilot/quadctl-passthrough.parm);
                                    # SITL's physics reads motor k from SERVOk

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
  velocity_bias_tau_s: 5.0          # not in the paper (0 = off): the velocity corrected by its slow bias
                                    # against the position's rate. ArduCopter SITL's estimate in 3 m/s wind
                                    # runs 2.7 cm/s downwind of it, which the law holds as a 1.5 cm offset

attitude_target_gains:              # the position gains the attitude-target profiles fly with, over
                                    # `gains` (their autopilot's attitude loop is slower than the SMC);
                                    # tuned on the in-process paper scenario with its inner loop
  ardupilot-guided:                 # ArduCopter's defaults (ATC_ANG_P 4.5, rate FF taken), ATC_INPUT_TC 0
    k2: [6.0, 6.0, 12.0]            # 1/s: at 12 the horizontal velocity loop met ArduPilot's attitude loop
                                    # on ArduCopter SITL: a 2 Hz oscillation, 2 of 5 flights tipped over;
                                    # 10 flew with twice the attitude jitter of 5-8; 6 keeps a factor 2
  px4-offboard:                     # PX4's defaults (MC_ROLL_P 6.5, roll/pitch rate FF dropped)
    k2: [8.0, 8.0, 12.0]            # 1/s: 12 horizontally oscillates against its attitude loop

loop:
  rate_hz: 250                      # paper scenario's control rate

sim:
  rate_hz: 1000                     # RK4 plant rate
  motor_time_constant_s: 0.0        # first-order motor lag; 0 = ideal motors
  drag_n_per_m_s: 0.3               # linear drag against the air-relative velocity (wind models)

daemon:                             # `quadctl run`
  link:
    url: udpout:127.0.0.1:14550     # Pixhawk on a UART: serial:/dev/ttySAC0:921600
    profile: ardupilot-passthrough  # per-motor PWM by RC_CHANNELS_OVERRIDE; "none" sends nothing
    system_id: 255                  # must equal the autopilot's MAV_GCS_SYSID (SYSID_MYGCS before 4.7)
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
