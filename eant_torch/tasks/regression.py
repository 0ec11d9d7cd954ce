"""A small synthetic regression task (fitness ``-RMSE``) for tests and examples."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from eant_torch.checks import check_int


class RegressionTask:
    """Fit ``targets [B, n_out]`` from ``inputs [B, n_in]``; fitness is ``-RMSE`` over all cases and outputs.

    ``evaluate(net, W)`` runs ``net(inputs, weights=W)`` (one batched pass for
    the ``P`` rows of ``W``) and returns float32 fitness ``[P]``, 0 being a
    perfect fit.
    """

    def __init__(self, *, inputs: torch.Tensor, targets: torch.Tensor):
        inputs, targets = torch.as_tensor(inputs), torch.as_tensor(targets)
        if inputs.ndim != 2 or inputs.shape[0] < 1:
            raise ValueError(f"inputs must have shape [B, n_inputs] with B >= 1, got {tuple(inputs.shape)}")
        if targets.ndim != 2 or targets.shape[0] != inputs.shape[0] or targets.shape[1] < 1:
            raise ValueError(
                f"targets must have shape [{inputs.shape[0]}, n_outputs] with n_outputs >= 1, got {tuple(targets.shape)}"
            )
        self.inputs = inputs.to(torch.float32).contiguous()
        self.targets = targets.to(torch.float32).contiguous()
        self.n_inputs, self.n_outputs = int(inputs.shape[1]), int(targets.shape[1])

    @classmethod
    def tanh_target(cls, *, n_samples: int = 64, n_inputs: int = 3, n_outputs: int = 1,
                    scale: float = 1.0, seed: int = 0) -> RegressionTask:
        """The noiseless target ``y = tanh(x @ A)``, ``x ~ U(-1, 1)``, ``A ~ scale * N(0, 1/n_inputs)``.

        A minimal genome with ``tanh`` output neurons can fit it exactly
        (input weights ``A``); a linear one only approximately.
        """
        for name, value in (("n_samples", n_samples), ("n_inputs", n_inputs), ("n_outputs", n_outputs)):
            check_int(name, value, 1)
        rng = np.random.default_rng(seed)
        x = rng.uniform(-1.0, 1.0, size=(n_samples, n_inputs))
        a = scale * rng.standard_normal((n_inputs, n_outputs)) / np.sqrt(n_inputs)
        return cls(inputs=torch.from_numpy(x), targets=torch.from_numpy(np.tanh(x @ a)))

    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor:
        """``-RMSE`` per row of ``weights [P, len(genome)]``."""
        outputs = net(self.inputs, weights=weights)  # [P, B, n_outputs]
        return -(outputs - self.targets).square().mean(dim=(1, 2)).sqrt()
