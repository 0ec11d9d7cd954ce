"""Controls: other methods run through the same run directory, checkpoints and reporters, for a fair
comparison with EANT (the NEAT control, :mod:`eant_torch.controls.neat_search`)."""
