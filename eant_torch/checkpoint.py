"""Checkpoints: the exploration state after each complete generation, written atomically.

The file is JSON (``checkpoint.json`` in the run directory): the state of
:class:`~eant_torch.exploration.ExplorationState` plus a fingerprint of the
configuration that determines the run's result, so a resume with another seed
or task is refused instead of silently mixing two runs. It is written to a
temporary file, flushed to disk and renamed into place, so a run killed at any
moment leaves either the previous or the new checkpoint, never half of one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from eant_torch.exploration import ExplorationState

CHECKPOINT = "checkpoint.json"
FORMAT = "eant-checkpoint/1"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file and the problem."""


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
    """The state and fingerprint in ``run_dir``, None if there is no checkpoint."""
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        return None
    try:
        payload = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: corrupt checkpoint, not readable JSON ({error}); "
                              "move it away to start the run afresh") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} checkpoint")
    try:
        state = ExplorationState.from_dict(payload["state"])
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: corrupt checkpoint ({type(error).__name__}: {error})") from None
    return state, payload.get("fingerprint", {})


def check_fingerprint(run_dir: str | os.PathLike, saved: dict[str, Any], current: dict[str, Any]) -> None:
    """Refuse to resume a run with a configuration that would change its result."""
    differing = sorted(k for k in set(saved) | set(current) if saved.get(k) != current.get(k))
    if differing:
        details = "; ".join(f"{k}: was {saved.get(k)!r}, now {current.get(k)!r}" for k in differing)
        raise CheckpointError(f"{Path(run_dir) / CHECKPOINT}: cannot resume with a different configuration ({details})")
