# Visual servoing, 3 DOF (paper 2.1, 5.1): 10 inputs (image error + 2 diagonal
# distances), 3 outputs (camera translation); 1023 training tasks, 1023 test tasks.
# seed fixes the data set (not the run: the run's seed is the top-level `seed`).
_target_: eant_torch.tasks.servo.ServoTask
dof: 3
split: train
seed: 0
compiled: true  # fused fitness kernel via torch.compile (false: eager, no start-up compile)
