# Visual servoing, 3 DOF, under realistic sensing and actuation (everything else as servo3dof.yaml).
# Values (eant_torch/tasks/sensing.py; all 0 in servo3dof.yaml, the paper's ideal setup):
# - feature_noise 1 px (std per image coordinate) of a 640 x 480 sensor (1 px = 4.17 um): a
#   conservative marker-centroid error (centroids of blobs are usually sub-pixel);
# - focal_error 0.05: the true focal length is the lens's nominal one within +-5 % (an uncalibrated
#   lens; controllers use the nominal 4 mm, networks never see f);
# - gain_error 0.03: each robot axis executes its commanded move within +-3 % (kinematic calibration);
# - move_noise 0.1 mm per translation component and move (a typical industrial arm's repeatability).
defaults:
  - servo3dof
  - _self_
feature_noise: 1.0  # px
focal_error: 0.05
gain_error: 0.03
move_noise: 0.1  # mm
