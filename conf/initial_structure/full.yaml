defaults:
  - full_schema
  - _self_
# Genetic programming's full method (paper 3.2): every branch has exactly `depth`
# hidden levels; inner neurons are fed by `width` hidden neurons, the deepest by inputs.
depth: 2
width: 2
input_fraction: 1.0
hidden_activation: tanh
