"""Structured configs derived from constructors: what every config group's component accepts.

A configurable component is a class with a typed, keyword-only constructor, the one place its
defaults, types and ranges are written. :func:`schema_of` derives a dataclass from it, and
:func:`register_schemas` stores one per component in Hydra's ConfigStore, where
``conf/<group>/*.yaml`` extend them (``defaults: [cmaes_schema, _self_]``). The components are
named by import path, so this module imports none of them: it sits below every layer that uses it.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from collections.abc import Sequence
from dataclasses import field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from hydra.utils import get_class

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


def register_schemas(groups: Sequence[str] | None = None) -> None:
    """Store the schema of every component of ``groups`` (all: None) in its group, as ``<name>_schema``."""
    store = ConfigStore.instance()
    for group, names in COMPONENTS.items():
        if groups is None or group in groups:
            for name, target in names.items():
                store.store(group=group, name=f"{name}_schema", node=schema_of(get_class(target)))
