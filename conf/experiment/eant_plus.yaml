# @package _global_
# EANT+ (not in the paper): what to run for the best servo controller at a given budget,
# growing from the minimal structure as the paper's variants do (docs/results/search/):
#   python train.py +experiment=eant_plus max_fevals=3000000
# What differs from cmaes_few, each measured on servo3dof (docs/results/search/probes.md):
# - a new hidden neuron reads every input and feeds every output (a fully connected
#   layer's neuron), two per structural step, and every offspring gets a new structure;
# - one CMA-ES run per offspring, its one result kept (the paper's 3 runs, 2 kept, end in
#   near-clones: docs/results/search/budget.md);
# - a run stops when its own candidates improved by less than 1e-5 over 100 generations
#   (the start point not counted: a grown network starts at its parent's optimum);
# - population 6, so that the budget buys generations of growth.
# Measured and left off (probes.md, session 8): halving={rung:200,eta:2} (better at 0.5 M, not
# later) and exploitation.inherit_stds=true (mixed over two seeds). For budgets of 3 M and more
# (session 9): halving={rung:200,eta:2} exploitation.window=1000
# exploitation.max_generations=100000000 (-0.0658 test at 3 M against -0.0673; worse at 0.5-1 M).
defaults:
  - override /exploitation: cmaes_few
experiment: eant_plus
population: 6
generations: 100              # a cap: bound the run with max_fevals
structural_mutation_probability: 1.0
mutation:
  input_fraction: 1.0
  feed_all_outputs: true
  new_neurons: 2
exploitation:
  runs: 1
  keep: 1
  window: 100
  window_counts_start: false
