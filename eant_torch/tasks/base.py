"""The interface every task provides (a structural protocol, no base class needed)."""

from __future__ import annotations

import pickle
from typing import Any, Protocol, runtime_checkable

import torch
from torch import nn


@runtime_checkable
class Task(Protocol):
    """A fitness function over a population of weight vectors for one structure.

    ``evaluate(net, W)`` takes a compiled network (``eant_torch.genome.compiler``) and
    weights ``W [P, len(genome)]`` and returns fitness ``[P]`` (higher is
    better; float64 or float32), evaluating all P candidates on all of the
    task's cases in batched tensor passes.
    """

    n_inputs: int
    n_outputs: int

    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class Subsampled(Protocol):
    """A task whose fitness averages over ``n_tasks`` cases and that can be restricted to some of them."""

    n_tasks: int

    def subset(self, indices: Any) -> Task:
        """The same fitness over the cases ``indices`` only."""
        ...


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


def network_dtype(net: nn.Module, weights: torch.Tensor) -> torch.dtype:
    """The floating dtype the network computes in (its ``dtype``, or its first tensor's), else the weights'."""
    dtype = getattr(net, "dtype", None)
    if isinstance(dtype, torch.dtype):
        return dtype
    for tensor in (*net.parameters(), *net.buffers()):
        if tensor.is_floating_point():
            return tensor.dtype
    return weights.dtype if weights.is_floating_point() else torch.get_default_dtype()


def checked_weights(net: nn.Module, weights: Any, *, n_inputs: int, n_outputs: int, task: str) -> torch.Tensor:
    """``weights [P, L]`` as a tensor in the network's dtype, after checking the network fits ``task``."""
    for name, needed in (("n_inputs", n_inputs), ("n_outputs", n_outputs)):
        have = getattr(net, name, None)
        if have is not None and have != needed:
            raise ValueError(f"net has {name}={have}, {task} needs {needed}")
    weights = torch.as_tensor(weights)
    n_weights = getattr(net, "n_weights", None)
    if weights.ndim != 2 or weights.shape[0] < 1 or (n_weights is not None and weights.shape[1] != n_weights):
        raise ValueError(f"weights must have shape [P, {n_weights or 'L'}] with P >= 1, got {list(weights.shape)}")
    if not weights.is_floating_point():
        raise ValueError(f"weights must be a floating-point tensor, got {weights.dtype}")
    return weights.to(network_dtype(net, weights))  # the network computes in its own dtype
