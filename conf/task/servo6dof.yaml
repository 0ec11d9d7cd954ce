# Visual servoing, 6 DOF (paper 2.1, 4.1): 16 inputs (image error + image features),
# 6 outputs (translation and rotation); 58,677 training tasks, 1023 test tasks.
_target_: eant_torch.tasks.servo.ServoTask
dof: 6
split: train
seed: 0
compiled: true  # fused fitness kernel via torch.compile (false: eager, no start-up compile)
