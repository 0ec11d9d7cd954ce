# @package _global_
# Paper 5.2, "CMA-ES EANT, few fevals": as cmaes_many, every CMA-ES stop criterion
# 10x stricter (exploitation/cmaes_few.yaml, the default exploitation).
defaults:
  - override /exploitation: cmaes_few
experiment: cmaes_few
