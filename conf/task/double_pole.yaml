defaults:
  - pole_schema
  - _self_
# Pole balancing, see docs/pole.md: Wieland's physics, RK4, 0.02 s per action.
# single_pole.yaml and double_pole_nv.yaml are this file with another variant.
variant: double_pole   # two poles, velocities observed
max_steps: null        # null: the literature's episode cap for this variant
force_map: logistic    # force = 10 tanh(y / 2) N from the linear output y; "clip": NEAT's (a - 0.5) * 20
seed: 0
