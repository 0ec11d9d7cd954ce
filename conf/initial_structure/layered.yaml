defaults:
  - layered_schema
  - _self_
# A fixed fully connected network: all inputs -> `hidden` tanh neurons -> every
# (linear) output, plus direct input -> output connections (the cmaes_fixed* controls).
hidden: 5
hidden_activation: tanh
direct: true
recurrent: false  # true: a fully recurrent hidden layer (memory, e.g. for double_pole_nv)
