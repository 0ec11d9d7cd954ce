defaults:
  - grow_schema
  - _self_
# Genetic programming's grow method (paper 3.2): like full, but every neuron above
# depth `depth` (outputs included) is a leaf, fed by inputs, with probability p_leaf.
depth: 2
width: 2
p_leaf: 0.5
input_fraction: 1.0
hidden_activation: tanh
