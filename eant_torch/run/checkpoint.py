"""Checkpoints: the exploration state after each complete generation, written atomically.

The file is JSON (``checkpoint.json`` in the run directory): the state of
:class:`~eant_torch.search.exploration.ExplorationState` plus a fingerprint of the
configuration that determines the run's result, so a resume with another seed
or task is refused instead of silently mixing two runs. It is written to a
temporary file, flushed to disk and renamed into place, so a run killed at any
moment leaves either the previous or the new checkpoint, never half of one.
"""

from __future__ import annotations

import inspect
import json
import math
import os
from pathlib import Path
from typing import Any

from hydra.utils import get_class

from eant_torch.checks import is_int, is_real, short_repr
from eant_torch.search.exploration import ExplorationState
from eant_torch.genome.linear import Genome, GenomeError

CHECKPOINT = "checkpoint.json"
FORMAT = "eant-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the field."""


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that readers see the old or the new file, whole."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    try:
        fd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(run_dir: str | os.PathLike, state: ExplorationState, *, fingerprint: dict[str, Any]) -> Path:
    """Write ``run_dir/checkpoint.json`` atomically."""
    path = Path(run_dir) / CHECKPOINT
    payload = {"format": FORMAT, "fingerprint": fingerprint, "state": state.to_dict()}
    atomic_write_text(path, json.dumps(payload))
    return path


def load_checkpoint(run_dir: str | os.PathLike) -> tuple[ExplorationState, dict[str, Any]] | None:
    """The state and fingerprint in ``run_dir``, None if there is no checkpoint.

    Every field is checked; a damaged one raises :class:`CheckpointError` naming it.
    """
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    advice = "restore it from a backup, or start afresh in another directory (or with overwrite=true)"
    try:
        payload = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        reason = "nested too deeply" if isinstance(error, RecursionError) else str(error)
        raise CheckpointError(f"{path}: corrupt checkpoint, not readable JSON ({reason}); {advice}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} checkpoint")
    try:
        _check_payload(payload)
        state = ExplorationState.from_dict(payload["state"])
    except _FieldError as error:
        raise CheckpointError(f"{path}: corrupt checkpoint: {error}; {advice}") from None
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: corrupt checkpoint ({type(error).__name__}: {error}); {advice}") from None
    return state, payload["fingerprint"]


class _FieldError(ValueError):
    """A checkpoint field with a missing or wrong value; the message starts with the field's path."""


def _get(data: dict[str, Any], key: str, where: str, check: str, *, optional: bool = False) -> Any:
    """``data[key]`` if it passes ``check`` (see :data:`_CHECKS`), else :class:`_FieldError`."""
    name = f"{where}.{key}"
    if key not in data:
        if optional:
            return None
        raise _FieldError(f"{name} is missing")
    value = data[key]
    if optional and value is None:
        return None
    test, wanted = _CHECKS[check]
    if not test(value):
        raise _FieldError(f"{name} must be {wanted}, got {short_repr(value)}")
    return value


def _is_number(value: Any) -> bool:
    return is_real(value) and not math.isnan(value)


_CHECKS = {
    "count": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    "number": (_is_number, "a number"),
    "seconds": (lambda v: _is_number(v) and 0 <= v < math.inf, "a finite number >= 0"),
    "text": (lambda v: isinstance(v, str), "a string"),
    "object": (lambda v: isinstance(v, dict), "an object"),
    "list": (lambda v: isinstance(v, list), "a list"),
    "rows": (lambda v: isinstance(v, list) and all(isinstance(row, dict) for row in v), "a list of objects"),
}


def _check_payload(payload: dict[str, Any]) -> None:
    """Check every field of a checkpoint's payload (types, ranges and the links between them)."""
    _get(payload, "fingerprint", "checkpoint", "object")
    state = _get(payload, "state", "checkpoint", "object")
    generation = _get(state, "generation", "state", "count")
    population = _get(state, "population", "state", "list")
    if not population:
        raise _FieldError("state.population is empty")
    ids, neuron_ids = set(), [-1]
    for index, member in enumerate(population):
        where = f"state.population[{index}]"
        if not isinstance(member, dict):
            raise _FieldError(f"{where} must be an object, got {short_repr(member)}")
        member_id = _get(member, "id", where, "count")
        if member_id in ids:
            raise _FieldError(f"{where}.id {member_id} is used twice")
        ids.add(member_id)
        _get(member, "fitness", where, "number")
        _get(member, "test_fitness", where, "number", optional=True)
        _get(member, "validation_fitness", where, "number", optional=True)
        _get(member, "parent", where, "count", optional=True)
        born = _get(member, "born", where, "count")
        if born > generation:
            raise _FieldError(f"{where}.born is {born}, after state.generation {generation}")
        _get(member, "origin", where, "text")
        _get(member, "fevals", where, "count")
        _get(member, "stats", where, "object")
        try:
            genome = Genome.from_dict(_get(member, "genome", where, "object"))
        except GenomeError as error:
            raise _FieldError(f"{where}.genome: {error}") from None
        neuron_ids.append(genome.max_neuron_id())
    next_member_id = _get(state, "next_member_id", "state", "count")
    if next_member_id <= max(ids):
        raise _FieldError(f"state.next_member_id is {next_member_id}, not above the member ids (up to {max(ids)})")
    next_neuron_id = _get(state, "next_neuron_id", "state", "count")
    if next_neuron_id <= max(neuron_ids):
        raise _FieldError(f"state.next_neuron_id is {next_neuron_id}, not above the neuron ids "
                          f"(up to {max(neuron_ids)})")
    _get(state, "fevals", "state", "count")
    _get(state, "wall_seconds", "state", "seconds")
    history = _get(state, "history", "state", "rows")
    if len(history) != generation + 1:
        raise _FieldError(f"state.history has {len(history)} rows, expected {generation + 1} "
                          f"(generations 0 to {generation})")
    _get(state, "lineage", "state", "rows", optional=True)
    solved_by = _get(state, "solved_by", "state", "count", optional=True)
    if solved_by is not None and solved_by not in ids:
        raise _FieldError(f"state.solved_by is {solved_by}, not a member of state.population")
    _get(state, "fevals_at_solve", "state", "count", optional=True)


def _without_new_defaults(saved: Any, current: Any) -> Any:
    """``current`` without the keys of a ``_target_`` section that ``saved`` lacks and that hold the default."""
    if not (isinstance(saved, dict) and isinstance(current, dict) and "_target_" in current
            and saved.get("_target_") == current["_target_"]):
        return current
    try:
        parameters = inspect.signature(get_class(current["_target_"])).parameters
    except Exception:  # an unknown target: compare as it is
        return current
    return {k: v for k, v in current.items()
            if k in saved or k not in parameters or parameters[k].default is inspect.Parameter.empty
            or parameters[k].default != v}


def check_fingerprint(run_dir: str | os.PathLike, saved: dict[str, Any], current: dict[str, Any]) -> None:
    """Refuse to resume a run with a configuration that would change its result.

    A key that the saved configuration lacks is no change when it holds its
    default: null at the top level, its class's default in a component (an
    option added to the code after the run started, which leaves the run's
    behaviour as it was).
    """
    current = {k: _without_new_defaults(saved.get(k), v) for k, v in current.items() if k in saved or v is not None}
    differing = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
    if differing:
        details = "; ".join(f"{k}: was {saved.get(k)!r}, now {current.get(k)!r}" for k in differing)
        raise CheckpointError(f"{Path(run_dir) / CHECKPOINT}: cannot resume with a different configuration ({details})")
