"""The run's typed configuration: structured configs for Hydra, checked once, at the edge.

Each configurable component is a class with a typed, keyword-only constructor; that constructor
is the one place its defaults, types and ranges are written. :func:`schema_of` derives a
structured config (a dataclass) from it, and :func:`register_schemas` stores one per component
in Hydra's ConfigStore (``conf/<group>/*.yaml`` extend them, so a preset lists only what it
changes). Hydra then refuses an unknown key or a value of the wrong type when it composes the
config; :func:`check` turns that refusal into one :class:`ConfigError` line naming the key, and
:func:`build_component` turns a range error of the constructor into one as well. The top level is
:class:`RunConfig`. Components receive plain typed values, never a DictConfig.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from eant_torch.checks import check_choice, check_in_range, check_int, check_probability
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

COMPONENTS: dict[str, dict[str, str]] = {
    "task": {"servo": "eant_torch.tasks.servo.ServoTask", "pole": "eant_torch.tasks.pole.PoleTask",
             "gym": "eant_torch.tasks.gym.GymTask"},
    "exploitation": {"cmaes": "eant_torch.exploitation.cmaes.CMAES", "es": "eant_torch.exploitation.es.EvolutionStrategy"},
    "mutation": {"structural": "eant_torch.genome.mutation.StructuralMutation"},
    "initial_structure": {"minimal": "eant_torch.genome.initial.Minimal", "full": "eant_torch.genome.initial.Full",
                          "grow": "eant_torch.genome.initial.Grow", "layered": "eant_torch.genome.initial.Layered"},
    "executor": {"serial": "eant_torch.executors.SerialExecutor", "process": "eant_torch.executors.ProcessExecutor",
                 "ray": "eant_torch.executors.RayExecutor"},
}
"""The components each group may name, stored as ``<group>/<name>_schema`` (e.g. ``exploitation/cmaes_schema``)."""

_PLAIN = (int, float, bool, str)


def _field_type(annotation: Any) -> Any:
    """The OmegaConf type of a constructor annotation: plain scalars and their Optional, else Any."""
    if annotation in _PLAIN:
        return annotation
    args = typing.get_args(annotation)
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and rest[0] in _PLAIN and len(args) == 2:
            return Optional[rest[0]]
    return Any


@functools.cache
def schema_of(cls: type) -> type:
    """A structured config (dataclass) of ``cls``'s keyword-only constructor: its keys, types and defaults.

    A parameter without a default becomes a required key (``???``); a type OmegaConf cannot check
    (a tensor, a tuple) is ``Any`` and left to the constructor; a parameter whose default is an
    object (not a scalar or None) is for code, not for config files, and is left out.
    """
    try:
        hints = typing.get_type_hints(cls.__init__)
    except NameError:  # an annotation only a type checker can resolve: the constructor checks those values
        hints = {}
    fields: list[tuple[str, Any, Any]] = [("_target_", str, field(default=f"{cls.__module__}.{cls.__qualname__}"))]
    for name, parameter in inspect.signature(cls).parameters.items():
        if parameter.kind in (parameter.VAR_KEYWORD, parameter.VAR_POSITIONAL):
            continue
        default = "???" if parameter.default is parameter.empty else parameter.default
        if default is None or isinstance(default, _PLAIN):
            fields.append((name, _field_type(hints.get(name, Any)), field(default=default)))
    return dataclasses.make_dataclass(f"{cls.__name__}Config", fields)


def register_schemas() -> None:
    """Store :class:`RunConfig` as ``run_schema`` and every component's schema in its group (idempotent)."""
    store = ConfigStore.instance()
    store.store(name="run_schema", node=RunConfig)
    for group, names in COMPONENTS.items():
        for name, target in names.items():
            store.store(group=group, name=f"{name}_schema", node=schema_of(get_class(target)))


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
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema_of(cls)), node)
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


def precheck(config_dir: str, overrides: list[str]) -> None:
    """Compose ``config.yaml`` with the command line's ``overrides`` (Hydra's own flags left out) and
    raise one :class:`ConfigError` line for a key or value Hydra refuses, before Hydra reports it at length."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    if any(arg in ("-m", "--multirun") for arg in overrides):
        return  # a sweep's values are lists of choices: Hydra checks each job as it composes it
    own = [arg for arg in overrides if not arg.startswith(("-", "hydra.", "hydra/", "+hydra.", "~hydra"))]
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
