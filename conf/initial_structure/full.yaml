# Genetic programming's full method (paper 3.2): every branch has exactly `depth`
# hidden levels; inner neurons are fed by `width` hidden neurons, the deepest by inputs.
_target_: eant_torch.genome.initial.Full
depth: 2
width: 2
input_fraction: 1.0
hidden_activation: tanh
