# @package _global_
# Paper 5.2, "Original EANT": ES exploitation, new hidden neurons connected to all inputs.
defaults:
  - override /exploitation: es
experiment: eant_original
population: 20
structural_mutation_probability: 0.5
crossover_probability: 0.0
mutation:
  input_fraction: 1.0
  p_add_recurrent: 0.0
  p_remove_recurrent: 0.0
