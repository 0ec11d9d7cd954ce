"""A task from a plain fitness function: ``FunctionTask(fitness, n_inputs=, n_outputs=)``.

``fitness(net, weights)`` follows :meth:`eant_torch.tasks.base.Task.evaluate`'s
batched contract: ``net`` is a compiled network (:class:`~eant_torch.genome.compiler.CompiledNetwork`),
``weights`` is ``[P, n_weights]`` (one candidate per row), and it returns ``P``
fitness values, higher is better. ``net(x, weights=weights)`` evaluates all
``P`` candidates on inputs ``x [B, n_inputs]`` in one pass, giving ``[P, B, n_outputs]``::

    xs = torch.linspace(-3, 3, 64)[:, None]

    def fitness(net, weights):
        return -(net(xs, weights=weights)[..., 0] - torch.sin(xs[:, 0])).square().mean(dim=1)

    task = FunctionTask(fitness, n_inputs=1, n_outputs=1)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from eant_torch.checks import check_int
from eant_torch.tasks.base import checked_weights

Fitness = Callable[[nn.Module, torch.Tensor], Any]


class FunctionTask:
    """A :class:`~eant_torch.tasks.base.Task` whose fitness is ``fitness(net, weights) -> [P]``.

    The returned values (a tensor, array or sequence of ``P`` numbers) are
    checked: one per weight row, else a ``ValueError`` naming the shape.
    With worker processes (``executor=process``) the task is pickled, so
    ``fitness`` must be a module-level function, not a lambda or a closure.
    """

    def __init__(self, fitness: Fitness, *, n_inputs: int, n_outputs: int):
        if not callable(fitness):
            raise ValueError(f"fitness must be a function fitness(net, weights) -> [P], got {fitness!r}")
        self.fitness = fitness
        self.n_inputs = check_int("n_inputs", n_inputs, 1)
        self.n_outputs = check_int("n_outputs", n_outputs, 1)

    @property
    def name(self) -> str:
        """The fitness function's importable name (``module.qualname``), for records."""
        fn = self.fitness
        return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__qualname__)}"

    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor:
        """``fitness(net, weights)`` as a floating tensor ``[P]``."""
        weights = checked_weights(net, weights, n_inputs=self.n_inputs, n_outputs=self.n_outputs,
                                  task=f"FunctionTask({self.name})")
        values = self.fitness(net, weights)
        try:
            values = torch.as_tensor(values)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"fitness {self.name} returned {type(values).__name__}, not a tensor of shape "
                             f"[{weights.shape[0]}]") from None
        population = weights.shape[0]
        if tuple(values.shape) != (population,):
            raise ValueError(f"fitness {self.name} returned shape {list(values.shape)}; it must return one value "
                             f"per weight row, shape [{population}] (weights are {list(weights.shape)})")
        if not values.is_floating_point():
            values = values.to(torch.float64)
        return values

    def __repr__(self) -> str:
        return f"FunctionTask({self.name}, n_inputs={self.n_inputs}, n_outputs={self.n_outputs})"
