"""Command-line tools over saved networks and runs: ``python -m eant_torch.cli.<tool>`` for
``evaluate``, ``baselines``, ``report``, ``prune`` and ``reoptimise``."""
