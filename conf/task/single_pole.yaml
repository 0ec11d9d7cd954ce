# Pole balancing with one pole (velocities observed); everything else as double_pole.yaml.
defaults:
  - double_pole
  - _self_
variant: single_pole
