"""The run directory: whether a run may write there, checked before anything is written.

A run writes its artefacts (:data:`ARTEFACTS`) into one directory. A
directory that holds a checkpoint is resumed (the configuration must match,
see :mod:`eant_torch.run.checkpoint`); a directory that holds another run's
results (:data:`RESULTS`, not empty) but no checkpoint is refused, because
starting afresh would overwrite them, unless the run says ``overwrite=true``,
which clears every artefact first. ``resume=<dir>`` must name an existing run directory with a
checkpoint, and the run then continues in that same directory.

:class:`RunDirCheck` is a Hydra callback that applies the same checks before
Hydra creates the directory, so a bad path is one line, not a traceback.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from eant_torch.run.checkpoint import CHECKPOINT, CheckpointError
from eant_torch.run.config import ConfigError

# The results of a run: written once its first generation is complete, never written over by another run.
RESULTS = ("history.jsonl", "members.jsonl", "best.json", "best_network.pt2", "best_topology.png")
# Everything a run writes into its directory (cleared by overwrite=true, nothing else is touched).
ARTEFACTS = (CHECKPOINT, *RESULTS, "config.yaml", "run.json", "neat.ini", "tensorboard")


class RunDirError(ConfigError):
    """A run directory (or ``resume=`` path) the run may not use; the message names the path."""


def check_run_dir(run_dir: str | os.PathLike, *, resume: str | os.PathLike | None = None,
                  overwrite: bool = False) -> bool:
    """Check that a run may write into ``run_dir``; True if it resumes a checkpoint there.

    Writes nothing. Raises :class:`RunDirError` for a ``resume=`` path that is
    missing, a file, another directory than ``run_dir`` or without checkpoint;
    for a ``run_dir`` that cannot be created or written; and for a ``run_dir``
    holding another run's artefacts but no checkpoint (unless ``overwrite``).
    """
    run_dir = Path(run_dir)
    if resume not in (None, ""):
        _check_resume(Path(resume), run_dir, overwrite=overwrite)
    ancestor = run_dir
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        where = "is a file" if ancestor == run_dir else f"cannot be created: {ancestor} is a file"
        raise RunDirError(f"run directory {run_dir} {where}, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        what = "is not writable" if ancestor == run_dir else f"cannot be created: {ancestor} is not writable"
        raise RunDirError(f"run directory {run_dir} {what}")
    if ancestor != run_dir or overwrite:
        return False
    if (run_dir / CHECKPOINT).exists():
        return True
    found = [name for name in RESULTS if (run_dir / name).is_file() and (run_dir / name).stat().st_size]
    if found:  # (a run killed in its first generation leaves only empty files: starting afresh loses nothing)
        raise RunDirError(
            f"run directory {run_dir} holds another run's results ({', '.join(found)}) but no {CHECKPOINT} "
            "to resume; choose another directory, or add overwrite=true to replace them")
    return False


def _check_resume(resume: Path, run_dir: Path, *, overwrite: bool) -> None:
    if overwrite:
        raise RunDirError(f"resume={resume} and overwrite=true contradict each other; drop one")
    if not resume.exists():
        raise RunDirError(f"resume={resume}: no such directory")
    if not resume.is_dir():
        raise RunDirError(f"resume={resume}: a file, not a run directory")
    if resume.resolve() != run_dir.resolve():
        raise RunDirError(f"resume={resume} but the run directory is {run_dir}: a run resumes in its own "
                          "directory (drop hydra.run.dir)")
    if not (resume / CHECKPOINT).is_file():
        raise RunDirError(f"resume={resume}: no {CHECKPOINT} there, nothing to resume")


def check_generation_resumable(run_dir: str | os.PathLike, generation: int, generations: int) -> None:
    """Refuse a checkpoint at ``generation`` that a run of ``generations`` generations cannot continue."""
    if generation > generations:
        raise CheckpointError(
            f"{Path(run_dir) / CHECKPOINT}: state.generation is {generation}, beyond generations="
            f"{generations}; pass generations={generation} or more to resume it")


def start_run_dir(run_dir: Path, cfg: DictConfig, *, task_name: str | None, overwrite: bool) -> str:
    """After every check: clear the directory if asked, write ``config.yaml`` and ``run.json``; the config's YAML."""
    if overwrite:
        clear_artefacts(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config_text = OmegaConf.to_yaml(cfg, resolve=True)
    (run_dir / "config.yaml").write_text(config_text)
    run_info = {"experiment": cfg.experiment, "task": task_name, "seed": cfg.seed}
    (run_dir / "run.json").write_text(json.dumps(run_info) + "\n")
    return config_text


def clear_artefacts(run_dir: str | os.PathLike) -> None:
    """Remove a previous run's artefacts from ``run_dir`` (for ``overwrite=true``); other files stay."""
    for name in ARTEFACTS:
        path = Path(run_dir) / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


class RunDirCheck(Callback):
    """Hydra callback: :func:`check_run_dir` before Hydra creates the run directory (single runs)."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            check_run_dir(config.hydra.run.dir, resume=config.get("resume"),
                          overwrite=bool(config.get("overwrite", False)))
        except RunDirError as error:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)
