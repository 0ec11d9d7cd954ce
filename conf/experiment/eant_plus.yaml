# @package _global_
# EANT+ (not in the paper): what to run for the best servo controller at a given budget,
# growing from the minimal structure as the paper's variants do (docs/results/search/):
#   python train.py +experiment=eant_plus max_fevals=3000000
# What differs from cmaes_few, each measured on servo3dof (docs/results/search/probes.md):
# - a structural step adds ten hidden neurons, each reading every input and going into an
#   output neuron while feeding every output, and no jumper is added or removed: the network
#   is one hidden layer (as a hand-picked fully connected one is) that grows ten neurons at
#   a time, and every offspring gets a new structure;
# - one CMA-ES run per offspring, its one result kept (the paper's 3 runs, 2 kept, end in
#   near-clones: docs/results/search/budget.md);
# - successive halving of each generation's runs: every offspring gets 200 CMA-ES
#   generations, the better half of those still going 400, and so on; the last one left
#   runs to its stop (eant_torch/search/halving.py);
# - a run stops when its own candidates improved by less than 1e-5 over 1,000 generations
#   (the start point not counted: a grown network starts at its parent's optimum), with no
#   cap on its generations, so that the run that survives halving converges;
# - population 6, so that the budget buys generations of growth;
# - the run's result is the member that scores best on the validation split (1,023 further
#   start poses, not the test split), not the best on train fitness: a larger layer can fit
#   the training poses closer and generalise worse (champion=validation; the search itself
#   is the same).
# Measured and left off: eight new neurons per step (4e-4 better at 3 M, 7e-4 worse at 0.5 M
# and 3e-4 at 1 M), twelve (its first layer converges only after about
# 950,000 evaluations), a warm start of the step sizes from the parent's run (later layers grow
# from the parent's optimum on a worse first layer: worse on test), offspring=6 and population=1; two or four neurons per step with the paper's parents and
# jumper operators, a window of 100 and the 10,000-generation cap (the search study's
# eant_plus_4n and eant_plus_2n* rows: worse at every budget); eight per step with the
# paper's parents and jumpers (eant_plus_8n: deeper networks, one of three seeds fails on a
# few unseen poses).
defaults:
  - override /exploitation: cmaes_grown
  - override /mutation: one_layer
experiment: eant_plus
population: 6
generations: 100              # a cap: bound the run with max_fevals
structural_mutation_probability: 1.0
champion: validation
halving:
  rung: 200
  eta: 2
