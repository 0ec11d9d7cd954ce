# Structural mutation (paper 3.3, 5.2): add sub-networks and forward jumpers;
# recurrent jumpers off for visual servoing. input_fraction: share of the
# inputs a new hidden neuron is connected to (1.0 original EANT, 0.5 CMA-ES EANT).
_target_: eant_torch.genome.mutation.StructuralMutation
p_add_subnetwork: 1.0
p_add_forward: 1.0
p_remove_forward: 0.5
p_add_recurrent: 0.0
p_remove_recurrent: 0.0
p_add_input: 0.0       # add an input connection to an existing neuron (paper Fig. 5; off in the paper's runs)
p_remove_input: 0.0    # remove one (never a neuron's last child)
input_fraction: 0.5
hidden_activation: tanh
feed_all_outputs: false  # true: a new hidden neuron also feeds every output (a fully connected layer's neuron)
new_neurons: 1          # sub-networks added by one add-subnetwork mutation (the paper: 1)
into_outputs: false     # true: a new hidden neuron goes into an output neuron, not into any neuron (one hidden layer)
self_recurrent: false   # true: a new hidden neuron also reads its own previous output (memory in one step)
