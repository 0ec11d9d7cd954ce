# Paper 3.2, 5.2: one neuron per output, each fed by all inputs (the paper's experiments).
_target_: eant_torch.genome.initial.Minimal
