# One hidden layer that grows ten neurons at a time (eant_plus): each new neuron reads every input
# and feeds every output, and no jumper is added or removed.
defaults:
  - structural_schema
  - _self_
p_add_forward: 0.0
p_remove_forward: 0.0
input_fraction: 1.0
feed_all_outputs: true
new_neurons: 10
into_outputs: true
