# quadctl configuration: the paper's S500 quadrotor ('+' layout, eq. 3).
#
# Values marked "placeholder" were lost with the paper's Tables 1 and 2 (the text
# extraction dropped them); replace them with your own identification
# (`quadctl identify` for the motor maps, a pendulum or CAD model for the inertia).

vehicle:
  # quadctl run and check-config refuse a vehicle with this key (without --allow-placeholder):
  # put in your own vehicle's numbers below, then delete it (a file over this one: `placeholder: null`).
  placeholder: "the paper's S500: mass, inertia and thrust factor are placeholders (its Table 1 was lost), the motor curve is the paper's"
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
  motor_time_constant_s: 0.0        # the motors' first-order lag as the observers model it (0: instant,
                                    # the paper's model); identify it on the vehicle (README: "The
                                    # realistic envelope"). sim.motor_time_constant_s is the plant's own
  output_channels: [9, 10, 11, 12]  # RC override channel of motor 1..4: RC 8 + k, which the failover
                                    # script puts on ArduPilot's Motor k (config/ardupilot/);
                                    # RC 1..4 are the pilot's sticks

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
  dist_filter_bw_rad_s: 0           # not in the paper: a low-pass of d-hat (rad/s; 0 = off). Cuts
                                    # EKF noise (README: "The realistic envelope")
  velocity_bias_tau_s: 0            # not in the paper (s; 0 = off): correct the velocity by its slow
                                    # bias against the position's rate (docs: configuration)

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
