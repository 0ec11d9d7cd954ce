# @package _global_
# Paper 5.2, "CMA-ES EANT, many fevals": 3 CMA-ES runs per individual, up to 2 kept,
# lax stop criteria (exploitation/cmaes_many.yaml); new hidden neurons connected to
# about 50 % of the inputs (mutation/default.yaml).
defaults:
  - override /exploitation: cmaes_many
experiment: cmaes_many
