# @package _global_
# 6 DOF visual servoing at an affordable cost (docs/results/servo6dof/): cmaes_few's loop,
# CMA-ES candidates scored on 2,048 of the 58,677 training moves (a fresh sample per run
# and generation; each generation's best, and so every kept result, on the full set),
# sigma0 0.3 (the 6 DOF outputs are smaller than 3 DOF's), and stop criteria sized for
# runs of minutes: improvement below 1e-5 over 500 generations, or 5,000 generations.
defaults:
  - override /task: servo6dof
  - override /exploitation: cmaes_few
experiment: servo6dof
population: 10
generations: 6
exploitation:
  sigma0: 0.3
  subsample: 2048
  window: 500
  tol_improvement: 1.0e-05
  max_generations: 5000
mutation:
  input_fraction: 0.5
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
