"""Checkpoints: the exploration state after each complete generation, written atomically.

The file is JSON (``checkpoint.json`` in the run directory): the state of
:class:`~eant_torch.search.exploration.ExplorationState` plus a fingerprint of the
configuration that determines the run's result, so a resume with another seed
or task is refused instead of silently mixing two runs. It is written to a
temporary file, flushed to disk and renamed into place, so a run killed at any
moment leaves either the previous or the new checkpoint, never half of one.
"""

from __future__ import annotations

import contextlib
import inspect
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

from hydra.utils import get_class

from eant_torch.checks import is_int, is_real
from eant_torch.search.exploration import ExplorationError, ExplorationState
from eant_torch.genome.linear import Genome, GenomeError, HugeInt, load_json, safe_repr

CHECKPOINT = "checkpoint.json"
FORMAT = "eant-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the field."""


class RunWriteError(ExplorationError):
    """A file could not be written (a full disk, a lost permission); the message names it and the free space.

    An :class:`~eant_torch.search.exploration.ExplorationError`, so a run stops
    with one line saying which checkpoint is intact (exit code 1). ``cause`` is
    the ``OSError``; no partial file is left behind.
    """

    def __init__(self, path: str | os.PathLike, cause: OSError):
        self.path, self.cause = Path(path), cause
        reason = cause.strerror or str(cause)
        super().__init__(f"cannot write {self.path}: {reason} ({free_space(self.path.parent)})")


def free_space(directory: str | os.PathLike) -> str:
    """``'12 KB free'``: the space left on the file system that holds ``directory`` (or its nearest ancestor)."""
    directory = Path(directory)
    while not directory.exists() and directory != directory.parent:
        directory = directory.parent
    try:
        free = shutil.disk_usage(directory).free
    except OSError:
        return "free space unknown"
    for unit in ("bytes", "KB", "MB", "GB"):
        if free < 1024 or unit == "GB":
            return f"{free:,} bytes free" if unit == "bytes" else f"{free:,.0f} {unit} free"
        free /= 1024
    raise AssertionError("unreachable")


def write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to the file descriptor ``fd`` (``os.write`` may write part of it)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, whole.

    The bytes go to ``<path>.tmp``, are flushed to disk and renamed into place
    (then the directory is synced). A failed write (``ENOSPC``, ...) removes the
    temporary file, leaves ``path`` as it was and raises :class:`RunWriteError`.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as error:  # also Ctrl-C in the middle: no temporary file stays behind
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(error, OSError):
            raise RunWriteError(path, error) from None
        raise
    sync_directory(path.parent)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sync_directory(directory: str | os.PathLike) -> None:
    """Flush a directory's entries (a rename, a new or removed file) to disk, where the system allows it."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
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
        payload = load_json(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        reason = "nested too deeply" if isinstance(error, RecursionError) else str(error)
        raise CheckpointError(f"{path}: corrupt checkpoint, not readable JSON ({reason}); {advice}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} checkpoint")
    try:
        _check_huge(payload)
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
        raise _FieldError(f"{name} must be {wanted}, got {safe_repr(value)}")
    if check == "count" and value >= COUNT_LIMIT:
        raise _FieldError(f"{name} must be below 2**63, got {safe_repr(value)}")
    return value


def _is_number(value: Any) -> bool:
    """A real number that a float64 holds (an integer of 400 digits is none), not NaN."""
    if not is_real(value):
        return False
    try:
        return not math.isnan(float(value))
    except OverflowError:
        return False


COUNT_LIMIT = 2**63  # counts and ids are int64 where the run keeps them in arrays


_CHECKS = {
    "count": (lambda v: is_int(v) and v >= 0, "an integer >= 0"),
    "number": (_is_number, "a number"),
    "seconds": (lambda v: _is_number(v) and 0 <= v < math.inf, "a finite number >= 0"),
    "text": (lambda v: isinstance(v, str), "a string"),
    "object": (lambda v: isinstance(v, dict), "an object"),
    "list": (lambda v: isinstance(v, list), "a list"),
    "rows": (lambda v: isinstance(v, list) and all(isinstance(row, dict) for row in v), "a list of objects"),
}


def _check_huge(payload: dict[str, Any]) -> None:
    """Refuse an integer literal too long to read (:class:`~eant_torch.genome.linear.HugeInt`) anywhere."""
    stack: list[tuple[str, Any]] = [(str(key), value) for key, value in payload.items()]
    while stack:
        where, value = stack.pop()
        if isinstance(value, HugeInt):
            raise _FieldError(f"{where} must be a number of 64 bits at most, got {value!r}")
        if isinstance(value, dict):
            stack.extend((f"{where}.{key}", child) for key, child in value.items())
        elif isinstance(value, list):
            stack.extend((f"{where}[{index}]", child) for index, child in enumerate(value))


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
            raise _FieldError(f"{where} must be an object, got {safe_repr(member)}")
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
