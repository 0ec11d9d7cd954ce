# @package _global_
# EANT+ for pole balancing (not in the paper): the pole experiment's solve-and-count loop
# with what pays on double pole without velocities (docs/results/pole.md):
#   python train.py +experiment=eant_plus_pole task=double_pole_nv
# What differs from experiment/pole.yaml:
# - a new hidden neuron reads its own previous output (mutation.self_recurrent): memory in
#   one structural step; recurrent jumpers elsewhere are drawn 5x less often, so that the
#   output's own recurrence (which balances but does not generalise) takes over less;
# - one CMA-ES run per offspring, its one result kept, and a run judged on its own
#   candidates (exploitation.count_start: false), as in eant_plus;
# - population 5: the budget buys generations of growth rather than width;
# - successive halving of each generation's runs (halving): every offspring gets 20 CMA-ES
#   generations, the better half of those still going 40, and so on; the last one runs to
#   its stop (10 seeds: mean 5,212 evaluations to solve against 6,261 without it).
# 20 seeds: every one solved, mean 4,177 and median 3,649 evaluations (docs/results/pole.md).
defaults:
  - override /exploitation: cmaes_pole
  - override /mutation: recurrent
experiment: eant_plus_pole
population: 5
generations: 30               # a cap; runs that solve stop long before
structural_mutation_probability: 1.0
halving:
  rung: 20
  eta: 2
exploitation:
  runs: 1
  keep: 1
  count_start: false
