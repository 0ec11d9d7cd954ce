# @package _global_
# Paper 5.2, "CMA-ES EANT, few fevals": as cmaes_many, every CMA-ES stop criterion 10x stricter.
defaults:
  - override /exploitation: cmaes_few
experiment: cmaes_few
population: 20
structural_mutation_probability: 0.5
crossover_probability: 0.0
mutation:
  input_fraction: 0.5
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
