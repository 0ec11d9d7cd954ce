# @package _global_
# Paper 5.2, "CMA-ES EANT, many fevals": new hidden neurons connected to about
# 50 % of the inputs; 3 CMA-ES runs per individual, up to 2 kept; lax stop criteria.
defaults:
  - override /exploitation: cmaes_many
experiment: cmaes_many
population: 20
structural_mutation_probability: 0.5
crossover_probability: 0.0
mutation:
  input_fraction: 0.5
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
