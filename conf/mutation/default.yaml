# Structural mutation (paper 3.3, 5.2): add sub-networks and forward jumpers, recurrent jumpers
# off, a new hidden neuron reading half the inputs (the CMA-ES variants; 1.0 is the original
# EANT's). The defaults of eant_torch.genome.mutation.StructuralMutation, where every key is documented.
defaults:
  - structural_schema
  - _self_
