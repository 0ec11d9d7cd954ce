# A fixed fully connected network: all inputs -> `hidden` tanh neurons -> every
# (linear) output, plus direct input -> output connections (the cmaes_fixed* controls).
_target_: eant_torch.genome.initial.Layered
hidden: 5
hidden_activation: tanh
direct: true
recurrent: false  # true: a fully recurrent hidden layer (memory, e.g. for double_pole_nv)
