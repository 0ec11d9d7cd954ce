# Visual servoing, 6 DOF, under realistic sensing and actuation (everything else as servo6dof.yaml).
# Values as servo3dof_real.yaml (1 px feature noise on a 640 x 480 sensor, +-5 % focal length,
# +-3 % gain per axis, 0.1 mm translation noise per move), plus turn_noise 0.0005 rad (0.03 deg)
# per rotation component and move: an industrial arm's orientation repeatability.
defaults:
  - servo6dof
  - _self_
feature_noise: 1.0  # px
focal_error: 0.05
gain_error: 0.03
move_noise: 0.1  # mm
turn_noise: 0.0005  # rad
