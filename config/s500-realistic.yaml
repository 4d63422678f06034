# quadctl configuration: the paper's S500 as a real one flies, with 20-50 ms motors, a few ms of
# link latency, an EKF with millimetres (motion capture) to centimetres (GPS) of noise and a mass
# known to +-30 %: issue 22's realistic envelope (`quadctl sweep --envelope`). What a companion
# flies (scripts/install-companion.sh installs it). Everything not below is s500.yaml's.
#
# Two sets of position gains, blended by the noise the controller measures on the position
# telemetry (gains.schedule; quadctl/core/control/schedule.py): the set under `gains` for a
# noisy vehicle, `gains.schedule.quiet` (the paper's stiffness and a torque lead for the
# motors' lag) for a quiet one. Measured in process (`quadctl sweep --envelope --seeds 3
# config/s500-realistic.yaml`, 2026-12-18): all 33 flights flew; the corners 0.28 (heavy),
# 0.23 (light) and 0.96 cm (GPS-grade EKF) RMS; `quiet` (1 mm EKF, 30 ms motors, 5 ms link)
# 5.4 us PWM step RMS, no spikes; the paper's scenario 1.33 cm (s500.yaml: 1.54), lag-50ms
# 1.32 cm. s500.yaml there: worst-light, worst-gps and lag-50ms leave the reference by metres,
# `quiet` 220 us and 106 spikes/s (docs/pages/tuning.md, "The realistic envelope").
base: s500.yaml

vehicle:
  frame: x                          # a stock S500 is an X: ArduPilot's Quad-X numbering (motor k on RC
                                    # 8 + k is Motor k), the shipped .parm's FRAME_TYPE 1. The envelope
                                    # flies as on the paper's '+' (sweep --envelope: the same to 0.01 cm)
  motor_time_constant_s: 0.03       # s: the observers integrate what lagging motors deliver, not
                                    # the command. Yours: a thrust step on a thrust stand, the time
                                    # to 63 % of the step (`quadctl identify` fits the static curves
                                    # only); 20-50 ms is usual for S500-class motors and props

gains:
  # At s500.yaml's 12/s horizontally with l_pos 50/s, the position loop met 50 ms motors and
  # 10 ms of latency on a vehicle 30 % lighter than the model (its loop gain 1.43x) in a 3 Hz
  # pitch oscillation: worst-light's failure. 8/s with the observer at 10/s holds it.
  k2: [8.0, 8.0, 12.0]              # 1/s
  l_pos: [10.0, 10.0, 10.0]         # 1/s
  # The command filter's second derivative drives the attitude loop into 50 ms motors at 40
  # rad/s (lag-50ms fails at 25 and 40); 15 rad/s flies it.
  cmd_filter_bw_rad_s: 15.0
  # d-hat low-passed: the observer's L times the EKF's velocity noise reaches U1 and tau
  # otherwise (ekf-5mm: 477 us of PWM step RMS at s500.yaml's settings).
  dist_filter_bw_rad_s: 20.0
  # Not in the paper (quadctl/core/control/schedule.py): the gains above are the noisy
  # vehicle's; with position telemetry of under noise_low_m (1 sigma) the controller flies
  # these, blended between by the noise it measures. Stiff enough for the paper's gust.
  schedule:
    quiet:
      k2: [14.0, 14.0, 12.0]        # 1/s
      l_pos: [50.0, 50.0, 50.0]     # 1/s
      cmd_filter_bw_rad_s: 40.0
      dist_filter_bw_rad_s: 0.0     # off
      motor_lead_s: 0.02            # s: the lead's zero at 30 ms, on the motors' lag
    noise_low_m: 0.0001
    noise_high_m: 0.0005
    release_s: 2.0
