# @package _global_
# Paper 5.2, "Original EANT": ES exploitation, new hidden neurons connected to all inputs.
defaults:
  - override /exploitation: es
experiment: eant_original
mutation:
  input_fraction: 1.0
