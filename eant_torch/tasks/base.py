"""The interface every task provides (a structural protocol, no base class needed)."""

from __future__ import annotations

import pickle
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn


@runtime_checkable
class Task(Protocol):
    """A fitness function over a population of weight vectors for one structure.

    ``evaluate(net, W)`` takes a compiled network (``eant_torch.network``) and
    weights ``W [P, len(genome)]`` and returns fitness ``[P]`` (higher is
    better; float64 or float32), evaluating all P candidates on all of the
    task's cases in batched tensor passes.
    """

    n_inputs: int
    n_outputs: int

    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor: ...


_BUILT: dict[bytes, Any] = {}


def _rebuild(cls: type, kwargs: dict[str, Any]) -> Any:
    """Unpickle a :class:`BuiltFromArguments` task: build it once per process."""
    key = pickle.dumps((cls.__module__, cls.__qualname__, sorted(kwargs.items())))
    if key not in _BUILT:
        _BUILT[key] = cls(**kwargs)
    return _BUILT[key]


class BuiltFromArguments:
    """Mixin for tasks that pickle as their (keyword) constructor arguments.

    Sending such a task to a worker process or Ray node ships only its
    arguments (a few bytes), and the worker builds the data set once and
    reuses it for every later job: jobs stay small however big the data set.
    """

    _arguments: dict[str, Any]

    def __new__(cls, *args: Any, **kwargs: Any):
        if args:
            raise TypeError(f"{cls.__name__} takes keyword arguments only")
        instance = super().__new__(cls)
        instance._arguments = dict(kwargs)
        return instance

    def __reduce__(self):
        return _rebuild, (type(self), self._arguments)
