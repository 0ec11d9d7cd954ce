"""XOR: no network without a hidden neuron solves it, so EANT has to grow one.

    python examples/xor.py             (EANT_EXAMPLE_BUDGET=N: N fitness evaluations)
"""

import os

import torch

import eant_torch

BUDGET = int(os.environ.get("EANT_EXAMPLE_BUDGET", 30_000))
inputs = torch.tensor([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]])
targets = torch.tensor([0.0, 1.0, 1.0, 0.0])


def fitness(net, weights):
    """Minus the mean squared error on the four cases, per candidate."""
    return -(net(inputs, weights=weights)[..., 0] - targets).square().mean(dim=1)


task = eant_torch.FunctionTask(fitness, n_inputs=2, n_outputs=1)
result = eant_torch.evolve(task, max_fevals=BUDGET, seed=0, population=10, structural_mutation_probability=1.0)
with torch.inference_mode():
    outputs = result.network()(inputs)[:, 0]
for x, y in zip(inputs.tolist(), outputs.tolist()):
    print(f"{x} -> {y:+.3f}")
solved = bool(((outputs > 0.5) == (targets > 0.5)).all())
print(f"{'solved' if solved else 'not solved'}: MSE {-result.fitness:.4f}, {result.genome.n_hidden} hidden neurons, "
      f"{result.fevals:,} evaluations")
