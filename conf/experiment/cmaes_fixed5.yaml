# @package _global_
# Control (not in the paper): CMA-ES on a fixed fully connected network, one hidden
# layer of 5 tanh neurons (and direct input -> output connections), linear outputs.
# No structural mutation: every generation each member's unchanged copy is re-optimised
# from its weights. Population and exploitation as cmaes_few, so budgets compare.
# Works for every task: python train.py +experiment=cmaes_fixed5 task=double_pole_nv
# (add initial_structure.recurrent=true where the task needs memory).
defaults:
  - override /exploitation: cmaes_few
  - override /initial_structure: layered
experiment: cmaes_fixed5
structural_mutation_probability: 0.0
initial_structure:
  hidden: 5
