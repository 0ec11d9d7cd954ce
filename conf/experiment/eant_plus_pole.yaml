# @package _global_
# EANT+ for pole balancing (not in the paper): the pole experiment's solve-and-count loop
# with what pays on double pole without velocities (docs/results/pole.md):
#   python train.py +experiment=eant_plus_pole task=double_pole_nv
# What differs from experiment/pole.yaml:
# - a new hidden neuron reads its own previous output (mutation.self_recurrent): memory in
#   one structural step; recurrent jumpers elsewhere are drawn 5x less often, so that the
#   output's own recurrence (which balances but does not generalise) takes over less;
# - an offspring inherits its parent's structure but not its weights: its CMA-ES run starts
#   from zero weights at sigma0 0.5 (exploitation.inherit_weights, exploitation.sigma0). The
#   weights a memoryless parent balances with are a trap its offspring rarely leave;
# - one CMA-ES run per offspring, its one result kept, and a run judged on its own
#   candidates (exploitation.count_start: false), as in eant_plus;
# - population 5: the budget buys generations of growth rather than width;
# - successive halving of each generation's runs (halving): every offspring gets 20 CMA-ES
#   generations, the better half of those still going 40, and so on; the last one runs to
#   its stop.
# Seeds 0-39: every one solved, mean 2,808 and median 2,174 evaluations (docs/results/pole.md).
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
  inherit_weights: false
  sigma0: 0.5
