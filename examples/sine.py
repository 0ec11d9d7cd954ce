"""Fit sin(x) on [-3, 3] with a network EANT grows: a FunctionTask is all it takes.

    python examples/sine.py            (EANT_EXAMPLE_BUDGET=N: N fitness evaluations)
"""

import os

import torch

import eant_torch

BUDGET = int(os.environ.get("EANT_EXAMPLE_BUDGET", 50_000))
xs = torch.linspace(-3.0, 3.0, 64)[:, None]  # 64 samples, 1 input


def fitness(net, weights):
    """Minus the RMSE of every candidate (a row of weights [P, n]): net(xs, weights=W) is [P, 64, 1]."""
    return -(net(xs, weights=weights)[..., 0] - torch.sin(xs[:, 0])).square().mean(dim=1).sqrt()


result = eant_torch.evolve(eant_torch.FunctionTask(fitness, n_inputs=1, n_outputs=1), max_fevals=BUDGET, seed=0)
print(f"RMSE {-result.fitness:.4f} with {result.genome.n_hidden} hidden neurons after {result.fevals:,} evaluations")
print(result.genome.render())
with torch.inference_mode():
    print("sin(1.0) ~", float(result.network()(torch.tensor([[1.0]]))[0, 0]))
