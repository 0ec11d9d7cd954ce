# Pole balancing with two poles, no velocities observed (the network needs memory);
# everything else as double_pole.yaml.
defaults:
  - double_pole
  - _self_
variant: double_pole_nv
