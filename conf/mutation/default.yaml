# Structural mutation (paper 3.3, 5.2): add sub-networks and forward jumpers, recurrent jumpers
# off (the defaults of eant_torch.genome.mutation.StructuralMutation, where every key is
# documented), a new hidden neuron reading half the inputs (the CMA-ES variants; the original
# EANT's 1.0 is experiment/eant_original.yaml's).
defaults:
  - structural_schema
  - _self_
input_fraction: 0.5
