# @package _global_
# A Gymnasium control problem with solve-and-count (docs/results/pole.md):
#   python train.py +experiment=gym task.env_id=CartPole-v1
# task.solve_return: a generation's best candidate whose mean training return (task.episodes
# episodes) reaches it is checked on 100 fresh episodes; the run stops once one passes
# (475: CartPole-v1's registered reward_threshold; null: run all generations).
defaults:
  - override /task: gym
  - override /exploitation: cmaes_few
experiment: gym
population: 4
generations: 10
task:
  solve_return: 475           # CartPole-v1, task/gym.yaml's env_id
mutation:
  p_add_recurrent: 0.5        # recurrent jumpers allowed (partially observed variants need them)
  p_remove_recurrent: 0.2
exploitation:
  sigma0: 1.0                 # unscaled observations; the threshold action needs only the sign
  window: 20
  tol_improvement: 1.0e-03
  tol_std: 1.0e-03
  max_generations: 100
