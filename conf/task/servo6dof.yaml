defaults:
  - servo_schema
  - _self_
# Visual servoing, 6 DOF (paper 2.1, 4.1): 16 inputs (image error + image features),
# 6 outputs (translation and rotation); 58,677 training tasks, 1023 test tasks.
dof: 6
split: train
seed: 0
compiled: true  # fused fitness kernel via torch.compile (false: eager, no start-up compile)
dtype: float64  # simulation precision; float32: faster on 6 DOF, fitness within 3e-7 relative (docs/servo.md measures both)
objective: one_step  # closed_loop: eq. (1) averaged over `steps` look-and-move steps; closed_loop_log: its log; closed_loop_task_log: each task's log error, averaged; closed_loop_success: each task's deciding error, logged (loop: stepwise; docs/servo.md)
steps: 10  # look-and-move steps of the closed-loop objective
one_step_weight: 0.0  # closed loop: weight of the first step (the one-step fitness) beside the mean over the steps
log_floor: 0.0  # the log objectives: a step's RMS error below this (mm) counts as this (precision beyond it earns nothing)
# Realistic sensing and actuation (all 0: the paper's ideal camera and robot; see servo*dof_real.yaml):
feature_noise: 0.0  # px of a 640 x 480 sensor, std per image coordinate
focal_error: 0.0  # true focal length = nominal x U(1 +- this), per task
gain_error: 0.0  # executed move = commanded x U(1 +- this), per task and axis
move_noise: 0.0  # mm, std per translation component and move
turn_noise: 0.0  # rad, std per rotation component and move
observation: paper  # ibvs: the network also sees the mean-matrix IBVS command (6 more inputs; loop: stepwise)
