# @package _global_
# Pole balancing with solve-and-count (docs/results/pole.md):
#   python train.py +experiment=pole task=double_pole_nv   (or task=double_pole, task=single_pole)
# The run stops after the generation in which a CMA-ES run first found a candidate
# that passes task.is_solved (100,000 steps; DPNV also >= 200 of 625 generalisation
# starts); the summary and history.jsonl give the fitness evaluations it took.
# The settings below are the tuned ones (what was tried: docs/results/pole.md).
defaults:
  - override /exploitation: cmaes_few
experiment: pole
population: 10                # enough diversity that no one non-generalising structure takes over
generations: 30               # a cap; runs that solve stop long before
structural_mutation_probability: 1.0  # every offspring tries a new structure
mutation:
  p_add_forward: 0.5
  p_remove_forward: 0.2
  p_add_recurrent: 1.0        # DPNV needs memory to estimate the velocities
  p_remove_recurrent: 0.2
  input_fraction: 1.0
exploitation:
  sigma0: 1.0                 # scaled inputs are O(0.1-1), useful gains are O(1-10)
  window: 20                  # stop a run whose best fitness gained < tol_improvement in 20 generations:
  tol_improvement: 1.0e-04    # a structure that cannot balance stops after ~20 x popsize fevals
  tol_std: 1.0e-03
  max_generations: 100        # per run: ~9-15 candidates x 100 generations at most
