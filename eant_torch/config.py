"""The run's configuration: a typed schema for Hydra and validation before any work.

The top level is a structured config (:class:`RunConfig`), so Hydra itself
refuses an unknown top-level key. The ``task``, ``exploitation``,
``mutation`` and ``executor`` nodes are ``_target_`` nodes naming a class with a typed,
keyword-only constructor; :func:`build` instantiates them and turns an
unknown key or a bad value into one :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, fields
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf

from eant_torch.genome import ACTIVATIONS


class ConfigError(ValueError):
    """A bad configuration value; the message starts with the key's full name."""


@dataclass
class RunConfig:
    """Top-level keys of ``conf/config.yaml`` (see README for each)."""

    seed: int = 0
    generations: int = 11
    max_fevals: Any = None
    population: int = 20
    structural_mutation_probability: float = 0.5
    crossover_probability: float = 0.0
    output_activation: str = "linear"
    selection: str = "paper"
    clone_tolerance: float = 1e-6
    initial_structure: Any = None
    pruning: Any = None
    mutation: Any = None
    task: Any = None
    exploitation: Any = None
    executor: Any = None
    resume: Any = None
    overwrite: bool = False
    progress: bool = True
    torch_threads: Any = 1
    export: bool = True
    experiment: str = "custom"


def register_schema() -> None:
    """Register :class:`RunConfig` as ``run_schema`` for ``conf/config.yaml``'s defaults."""
    ConfigStore.instance().store(name="run_schema", node=RunConfig)


def _first_set(*values: Any) -> Any:
    return next((v for v in values if v not in (None, "")), None)


def register_resolvers() -> None:
    """``${first_set:a,b}``: the first of its arguments that is set (used for the run dir)."""
    if not OmegaConf.has_resolver("first_set"):
        OmegaConf.register_new_resolver("first_set", _first_set)


def check_run_config(cfg: DictConfig) -> None:
    """Validate the top-level values (sizes, probabilities)."""
    def positive(key: str, value: int) -> None:
        if value < 1:
            raise ConfigError(f"{key} must be >= 1, got {value}")

    def probability(key: str, value: float) -> None:
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{key} must be a probability in [0, 1], got {value}")

    known = {f.name for f in fields(RunConfig)}
    for key in cfg:
        if key not in known:
            raise ConfigError(f"{key}: unknown top-level key (known: {', '.join(sorted(known))})")
    positive("population", cfg.population)
    if cfg.generations < 0:
        raise ConfigError(f"generations must be >= 0, got {cfg.generations}")
    if cfg.max_fevals is not None and (isinstance(cfg.max_fevals, bool) or not isinstance(cfg.max_fevals, int)
                                       or cfg.max_fevals < 1):
        raise ConfigError(f"max_fevals must be null or an integer >= 1, got {cfg.max_fevals!r}")
    if cfg.torch_threads is not None and (not isinstance(cfg.torch_threads, int) or cfg.torch_threads < 1):
        raise ConfigError(f"torch_threads must be null or an integer >= 1, got {cfg.torch_threads!r}")
    if cfg.seed < 0:
        raise ConfigError(f"seed must be >= 0, got {cfg.seed}")
    probability("structural_mutation_probability", cfg.structural_mutation_probability)
    probability("crossover_probability", cfg.crossover_probability)
    if cfg.output_activation not in ACTIVATIONS:
        raise ConfigError(f"output_activation must be one of {', '.join(ACTIVATIONS)}, got {cfg.output_activation!r}")
    from eant_torch.selection import SELECTION_RULES

    if cfg.selection not in SELECTION_RULES:
        raise ConfigError(f"selection must be {' or '.join(SELECTION_RULES)}, got {cfg.selection!r}")
    if not 0.0 <= cfg.clone_tolerance < 1.0:
        raise ConfigError(f"clone_tolerance must be in [0, 1), got {cfg.clone_tolerance}")
    if cfg.pruning is not None and (isinstance(cfg.pruning, bool) or not isinstance(cfg.pruning, (int, float))
                                    or not 0.0 <= cfg.pruning < 1.0):
        raise ConfigError(f"pruning must be null or a tolerance in [0, 1), got {cfg.pruning!r}")
    for key in ("task", "exploitation", "executor", "mutation", "initial_structure"):
        node = cfg.get(key)
        if not isinstance(node, DictConfig) or "_target_" not in node:
            raise ConfigError(f"{key} must be a config group with a _target_ (choose one in conf/{key}/)")


def instantiate(cfg: DictConfig, key: str, **extra: Any) -> Any:
    """Build ``cfg[key]`` (a ``_target_`` node), naming the key in every error."""
    node = cfg[key]
    try:
        cls = get_class(node._target_)
    except Exception as error:  # hydra raises a generic error for a bad path
        raise ConfigError(f"{key}._target_: cannot import {node._target_!r} ({error})") from None
    kwargs = {k: v for k, v in OmegaConf.to_container(node, resolve=True).items() if k != "_target_"}
    kwargs.update(extra)
    params = inspect.signature(cls).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        for name in kwargs:
            if name not in params:
                known = ", ".join(sorted(p for p in params if p not in extra)) or "none"
                raise ConfigError(f"{key}.{name}: unknown key for {cls.__name__} (known: {known})")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as error:
        raise ConfigError(f"{key}: {error}") from None
