"""The run's typed configuration: structured configs for Hydra, checked once, at the edge.

Each configurable component is a class with a typed, keyword-only constructor; that constructor
is the one place its defaults, types and ranges are written. :mod:`eant_torch.schemas` derives a
structured config (a dataclass) from it and stores one per component in Hydra's ConfigStore
(``conf/<group>/*.yaml`` extend them, so a preset lists only what it changes); the top level is
:class:`RunConfig`. Hydra then refuses an unknown key or a value of the wrong type when it composes
the config; :func:`check` turns that refusal into one :class:`ConfigError` line naming the key, and
:func:`build_component` turns a range error of the constructor into one as well. Components
receive plain typed values, never a DictConfig.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from eant_torch.checks import check_choice, check_in_range, check_int, check_probability
from eant_torch.schemas import register_schemas as register_components, schema_of
from eant_torch.genome.linear import ACTIVATIONS
from eant_torch.search.selection import SELECTION_RULES


class ConfigError(ValueError):
    """A bad configuration value; the message starts with the key's full name."""


CHAMPION_RULES = ("validation",)  # champion: how the run's result is chosen (null: best train fitness)


@dataclass
class HalvingConfig:
    """Successive halving of each generation's CMA-ES runs (:mod:`eant_torch.search.halving`)."""

    rung: int = 200  # CMA-ES generations of the first rung
    eta: float = 2.0  # each rung keeps 1/eta of the runs still going, for eta times the generations


@dataclass
class RunConfig:
    """The top-level keys of ``conf/config.yaml``; the groups are typed by their own schemas."""

    seed: int = 0  # determines the whole run (with the config)
    generations: int = 11  # exploration generations after the initial exploitation
    max_fevals: Optional[int] = None  # a budget: the run ends once this many fitness evaluations are spent
    halving: Any = None  # {rung: R, eta: E} (HalvingConfig): successive halving of each generation's CMA-ES runs
    population: int = 20  # up to this many individuals in the exploration
    offspring: Optional[int] = None  # offspring per generation (null: one per member, the paper's)
    structural_mutation_probability: float = 0.5
    crossover_probability: float = 0.0  # off in the paper's experiments
    output_activation: str = "linear"  # activation of the output neurons of the initial network
    selection: str = "paper"  # paper: a structure at most doubles per generation, near-clones kept once
    clone_tolerance: float = 1e-6  # near-clones: same structure, train fitness equal within this (relative)
    champion: Optional[str] = None  # the run's result: null, the best on train fitness; validation: on that split
    pruning: Optional[float] = None  # a tolerance (e.g. 0.005): prune the final champion into best_pruned.json
    resume: Optional[str] = None  # a run directory to continue from its last complete generation
    overwrite: bool = False  # clear a previous run's results from the run directory and start afresh
    progress: bool = True  # progress bars on a terminal
    torch_threads: Optional[int] = 1  # torch threads in this process (1: as in pool workers, same floats)
    export: bool = True  # also save the best network as a torch.export program
    experiment: str = "custom"
    task: Any = None
    exploitation: Any = None
    mutation: Any = None
    initial_structure: Any = None
    executor: Any = None
    neat: Any = None


GROUPS = ("task", "exploitation", "mutation", "initial_structure", "executor")
"""The ``_target_`` groups of an EANT run, each typed by the schema of the class it names."""
EANT_KEYS = ("offspring", "structural_mutation_probability", "crossover_probability", "output_activation",
             "selection", "clone_tolerance", "champion", "halving")
"""Top-level keys of EANT's search that a NEAT run (a ``neat`` node) must leave at their defaults."""


def register_schemas() -> None:
    """Store :class:`RunConfig` as ``run_schema`` and every component's schema in its group (idempotent)."""
    ConfigStore.instance().store(name="run_schema", node=RunConfig)
    register_components()


def _first_set(*values: Any) -> Any:
    return next((v for v in values if v not in (None, "")), None)


def register_resolvers() -> None:
    """``${first_set:a,b}``: the first of its arguments that is set (used for the run dir)."""
    if not OmegaConf.has_resolver("first_set"):
        OmegaConf.register_new_resolver("first_set", _first_set)


def composition_error(error: BaseException) -> ConfigError:
    """Hydra's or OmegaConf's refusal of an override or a key, as one line naming the key."""
    cause = error
    while not isinstance(cause, OmegaConfBaseException) and cause.__cause__ is not None:
        cause = cause.__cause__
    message = str(cause).strip().splitlines()[0] if str(cause).strip() else type(cause).__name__
    key = getattr(cause, "full_key", None)
    if key and isinstance(cause, OmegaConfBaseException):
        if message.startswith("Key '") and " not in " in message:
            message = "unknown key"
        return ConfigError(f"{key}: {message}")
    return ConfigError(message)


def check(cfg: DictConfig) -> None:
    """Check the top-level values of a composed run config (the groups are checked as they are built)."""
    known = {f.name for f in dataclasses.fields(RunConfig)}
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
    for key in ("task", "neat") if neat else GROUPS:
        node = cfg.get(key)
        if not isinstance(node, DictConfig) or "_target_" not in node:
            where = "conf/experiment/neat.yaml" if key == "neat" else f"conf/{key}/"
            raise ConfigError(f"{key} must be a config group with a _target_ (choose one in {where})")
    if neat:  # the NEAT control has none of EANT's parts: a value set for them would be ignored
        for key in GROUPS[1:]:
            if cfg.get(key) is not None:
                raise ConfigError(f"{key}: EANT's, not used by the NEAT control (neat: is set); drop the override")
        defaults = RunConfig()
        for key in EANT_KEYS:
            if cfg[key] != getattr(defaults, key):
                raise ConfigError(f"{key}={cfg[key]}: EANT's, not used by the NEAT control (neat: is set); drop it")


def halving_config(node: Any) -> HalvingConfig:
    """``halving`` as a :class:`HalvingConfig` (raises :class:`ConfigError` naming a bad key)."""
    if not isinstance(node, DictConfig):
        raise ConfigError(f"halving must be null or {{rung: R, eta: E}}, got {node!r}")
    try:
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(HalvingConfig), node))
    except OmegaConfBaseException as error:
        raise ConfigError(f"halving.{composition_error(error)}") from None


def typed(cfg: DictConfig, key: str) -> dict[str, Any]:
    """``cfg[key]`` as plain typed keyword arguments, checked against its class's schema (unknown keys, types)."""
    node = cfg[key]
    try:
        cls = get_class(node._target_)
    except Exception as error:  # hydra raises a generic error for a bad path
        raise ConfigError(f"{key}._target_: cannot import {node._target_!r} ({error})") from None
    schema = schema_of(cls)
    known = [f.name for f in dataclasses.fields(schema)]
    for name in node:
        if name not in known:
            raise ConfigError(f"{key}.{name}: unknown key (known: {', '.join(sorted(known[1:]))})")
    try:
        # the node's plain values, typed afresh: a node unpickled in a worker carries another copy of the schema
        merged = OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.to_container(node, resolve=True))
        values = OmegaConf.to_container(merged, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException as error:
        problem = composition_error(error)
        name = str(problem)
        raise ConfigError(name if name.startswith(f"{key}.") else f"{key}.{name}") from None
    values.pop("_target_")
    return values


def build_component(cfg: DictConfig, key: str, **extra: Any) -> Any:
    """Build ``cfg[key]`` (a ``_target_`` node) from typed values, naming the key in every error."""
    values = {**typed(cfg, key), **extra}
    cls = get_class(cfg[key]._target_)
    try:
        return cls(**values)
    except (ValueError, TypeError) as error:
        message = str(error)
        first = message.split(" ", 1)[0]
        raise ConfigError(f"{key}.{message}" if first in values else f"{key}: {message}") from None


OTHER_CONFIG = ("-m", "--multirun", "-cn", "--config-name", "-cp", "--config-path", "-cd", "--config-dir")
"""Hydra flags after which :func:`precheck` leaves the command line to Hydra."""


def precheck(config_dir: str, overrides: list[str]) -> None:
    """Compose ``config.yaml`` with the command line's ``overrides`` (Hydra's own flags left out) and
    raise one :class:`ConfigError` line for a key or value Hydra refuses, before Hydra reports it at length."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    if any(arg.split("=", 1)[0] in OTHER_CONFIG for arg in overrides):
        return  # a sweep's values are lists of choices, another config is another config: Hydra checks those
    own = [arg for arg in overrides if "=" in arg and not arg.startswith(("-", "hydra.", "hydra/", "+hydra.", "~hydra"))]
    register_schemas()
    register_resolvers()
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        try:
            compose(config_name="config", overrides=own)
        except (HydraException, OmegaConfBaseException, ValueError) as error:
            raise composition_error(error) from None
        except Exception as error:  # e.g. an override into a key that is null: name the override
            for end in range(1, len(own) + 1):
                try:
                    compose(config_name="config", overrides=own[:end])
                except Exception:
                    raise ConfigError(f"{own[end - 1]}: cannot be applied ({type(error).__name__}: "
                                      f"{str(error).splitlines()[0] if str(error) else ''}); "
                                      "to set a key of a null group write key={...}") from None
            raise ConfigError(f"the overrides cannot be applied: {error}") from None
