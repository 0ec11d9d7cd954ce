# Structural mutation with memory (pole balancing without velocities): recurrent jumpers added and
# removed, each new hidden neuron reading every input and its own previous output.
defaults:
  - structural_schema
  - _self_
p_add_forward: 0.5
p_remove_forward: 0.2
p_add_recurrent: 0.2
p_remove_recurrent: 0.2
input_fraction: 1.0
self_recurrent: true
