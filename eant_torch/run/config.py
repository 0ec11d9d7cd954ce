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

from eant_torch.checks import check_choice, check_in_range, check_int, check_probability
from eant_torch.genome.linear import ACTIVATIONS


class ConfigError(ValueError):
    """A bad configuration value; the message starts with the key's full name."""


@dataclass
class RunConfig:
    """Top-level keys of ``conf/config.yaml`` (see README for each)."""

    seed: int = 0
    generations: int = 11
    max_fevals: Any = None
    halving: Any = None
    population: int = 20
    offspring: Any = None
    structural_mutation_probability: float = 0.5
    crossover_probability: float = 0.0
    output_activation: str = "linear"
    selection: str = "paper"
    clone_tolerance: float = 1e-6
    champion: Any = None
    initial_structure: Any = None
    pruning: Any = None
    mutation: Any = None
    task: Any = None
    exploitation: Any = None
    executor: Any = None
    neat: Any = None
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
    """Validate the top-level values (sizes, probabilities, choices)."""
    from eant_torch.search.selection import SELECTION_RULES

    known = {f.name for f in fields(RunConfig)}
    for key in cfg:
        if key not in known:
            raise ConfigError(f"{key}: unknown top-level key (known: {', '.join(sorted(known))})")
    try:
        check_int("population", cfg.population, 1)
        check_int("offspring", cfg.offspring, 1, none_ok=True)
        check_int("generations", cfg.generations, 0)
        check_int("max_fevals", cfg.max_fevals, 1, none_ok=True)
        check_int("torch_threads", cfg.torch_threads, 1, none_ok=True)
        check_int("seed", cfg.seed, 0)
        check_probability("structural_mutation_probability", cfg.structural_mutation_probability)
        check_probability("crossover_probability", cfg.crossover_probability)
        check_choice("output_activation", cfg.output_activation, ACTIVATIONS)
        check_choice("selection", cfg.selection, SELECTION_RULES)
        if cfg.champion is not None:
            check_choice("champion", cfg.champion, CHAMPION_RULES)
        check_in_range("clone_tolerance", cfg.clone_tolerance, 0.0, 1.0, high_open=True)
        check_in_range("pruning", cfg.pruning, 0.0, 1.0, high_open=True, none_ok=True)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    neat = cfg.get("neat") is not None
    for key in ("task", "neat") if neat else ("task", *EANT_GROUPS):
        node = cfg.get(key)
        if not isinstance(node, DictConfig) or "_target_" not in node:
            where = "conf/experiment/neat.yaml" if key == "neat" else f"conf/{key}/"
            raise ConfigError(f"{key} must be a config group with a _target_ (choose one in {where})")
    if neat:
        _check_neat_run(cfg)


# The parts of an EANT run; a NEAT run (a `neat` node, conf/experiment/neat.yaml) has none of them.
EANT_GROUPS = ("exploitation", "executor", "mutation", "initial_structure")
EANT_KEYS = ("offspring", "structural_mutation_probability", "crossover_probability", "output_activation",
             "selection", "clone_tolerance", "champion")
CHAMPION_RULES = ("validation",)  # champion: how the run's result is chosen (null: best train fitness)


def _check_neat_run(cfg: DictConfig) -> None:
    """A NEAT run refuses EANT's groups and any EANT-only key set away from its default."""
    for key in EANT_GROUPS:
        if cfg.get(key) is not None:
            raise ConfigError(f"{key}: EANT's, not used by the NEAT control (neat: is set); drop the override")
    defaults = RunConfig()
    for key in EANT_KEYS:
        if cfg[key] != getattr(defaults, key):
            raise ConfigError(f"{key}={cfg[key]}: EANT's, not used by the NEAT control (neat: is set); drop it")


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
