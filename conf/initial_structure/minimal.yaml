defaults:
  - minimal_schema
  - _self_
# Paper 3.2, 5.2: one neuron per output, each fed by all inputs (the paper's experiments).
