# @package _global_
# Control (the issue's NEAT comparison, docs/neat.md): NEAT as neat-python implements it,
# with its standard settings (conf/neat/default.ini: population 150, its speciation,
# stagnation and reproduction; bias fixed at 0, the one change, as EANT's neurons have
# none), on the same task through the same fitness, seeds, test split and budget:
#   python train.py +experiment=neat max_fevals=3000000    (the EANT run's fitness evaluations)
# Works for any task with n inputs and m outputs (feed-forward: no recurrent state).
# None of EANT's parts (exploitation, mutation, initial structure, executor) take part.
defaults:
  - override /exploitation: null
  - override /mutation: null
  - override /initial_structure: null
  - override /executor: null
experiment: neat
population: 150               # neat-python's pop_size (its standard 150)
generations: 1000000          # NEAT generations after the first: a cap, the budget ends the run
max_fevals: 3000000           # the budget: about the README's cmaes_few run (2,981,216 fevals)
neat:
  _target_: eant_torch.controls.neat_search.NeatSettings
  config_file: null           # a neat-python config (null: conf/neat/default.ini)
  checkpoint_every: 10        # generations between checkpoints (the result does not depend on it)
