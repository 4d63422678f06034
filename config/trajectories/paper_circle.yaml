# Eq. 84 of the paper: [0.5 sin(2πt/40), 0.5 cos(2πt/40), 1], yaw 0, one full turn.
trajectory:
  type: circle
  center_m: [0.0, 0.0, 1.0]
  radius_m: 0.5
  period_s: 40.0
  duration_s: 40.0
  yaw_deg: 0.0
