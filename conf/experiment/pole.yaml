# @package _global_
# Pole balancing with solve-and-count (docs/results/pole.md):
#   python train.py +experiment=pole task=double_pole_nv   (or task=double_pole, task=single_pole)
# The run stops after the generation in which a CMA-ES run first found a candidate
# that passes task.is_solved (100,000 steps; DPNV also >= 200 of 625 generalisation
# starts); the summary and history.jsonl give the fitness evaluations it took.
# The settings below are the tuned ones (what was tried: docs/results/pole.md).
defaults:
  - override /exploitation: cmaes_pole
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
