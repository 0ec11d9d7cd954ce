"""One training run from a composed Hydra config: build, resume, explore, summarise.

``train.py`` is a thin Hydra entry point around :func:`train`. The run
directory (:mod:`eant_torch.run.directory`), every config value and the checkpoint
to resume are checked before the first file is written, so a bad value stops
the run at once with one :class:`~eant_torch.run.config.ConfigError` or
:class:`~eant_torch.run.checkpoint.CheckpointError` line.
"""

from __future__ import annotations

import inspect
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from eant_torch.run.checkpoint import CHECKPOINT, CheckpointError, check_fingerprint, load_checkpoint
from eant_torch.run.config import ConfigError, check_run_config, instantiate
from eant_torch.executors import Executor
from eant_torch.exploitation.base import Exploiter
from eant_torch.search.exploration import Exploration, ExplorationError, ExplorationState, InitialStructure, Mutator
from eant_torch.search.halving import Halving, Pausable
from eant_torch.run.reporters import BestWriter, CheckpointWriter, HistoryWriter, ProgressBars, TensorBoardReporter
from eant_torch.tasks.base import Task
from eant_torch.run.directory import check_generation_resumable, check_run_dir, start_run_dir

# Keys that do not change a run's result; all others must match to resume.
NOT_IN_FINGERPRINT = ("generations", "max_fevals", "resume", "overwrite", "progress", "executor", "export", "pruning")


@dataclass
class Built:
    """The components of a run, built from its config."""

    task: Task
    test_task: Task | None
    validation_task: Task | None
    exploiter: Exploiter
    mutation: Mutator
    executor: Executor
    initial_structure: InitialStructure
    halving: Halving | None = None


def fingerprint(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config items that determine the run's result."""
    data = OmegaConf.to_container(cfg, resolve=True)
    return {k: v for k, v in data.items() if k not in NOT_IN_FINGERPRINT}


def build(cfg: DictConfig) -> Built:
    """Validate ``cfg`` and build every component (raises :class:`ConfigError`)."""
    check_run_config(cfg)
    exploiter = instantiate(cfg, "exploitation")
    mutation = instantiate(cfg, "mutation")
    task = instantiate(cfg, "task")
    test_task = validation_task = None
    task_class = type(task)
    has_splits = "split" in inspect.signature(task_class).parameters
    if has_splits:
        test_task = instantiate(cfg, "task", split="test")
    if cfg.champion == "validation":
        if not has_splits:
            raise ConfigError(f"champion=validation: the task {task_class.__name__} has no validation split")
        validation_task = instantiate(cfg, "task", split="validation")
    halving = build_halving(cfg.halving, exploiter)
    executor = instantiate(cfg, "executor")
    initial_structure = instantiate(cfg, "initial_structure")
    return Built(task=task, test_task=test_task, validation_task=validation_task, exploiter=exploiter,
                 mutation=mutation, executor=executor, initial_structure=initial_structure, halving=halving)


def build_halving(node: Any, exploiter: Exploiter) -> Halving | None:
    """``halving`` (null, or ``{rung: R, eta: E, rank: K}``) for ``exploiter`` (raises :class:`ConfigError`)."""
    if node is None:
        return None
    if not isinstance(node, DictConfig) or set(node) - {"rung", "eta", "rank"} or "rung" not in node:
        raise ConfigError(f"halving must be null or {{rung: R, eta: E, rank: K}} (eta and rank optional), got {node!r}")
    if not isinstance(exploiter, Pausable):
        raise ConfigError(f"halving needs an exploitation whose runs can pause (CMA-ES), not {type(exploiter).__name__}")
    try:
        return Halving(**OmegaConf.to_container(node, resolve=True))
    except ValueError as error:
        raise ConfigError(str(error)) from None


def crossover_operator():
    from eant_torch.genome.crossover import crossover

    return crossover


def train(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None = None) -> ExplorationState:
    """Run (or resume) the exploration described by ``cfg`` in ``run_dir``.

    A config with a ``neat`` node runs the NEAT control instead
    (:func:`eant_torch.controls.neat_search.train_neat`, which returns its own state).

    ``task_name`` (the Hydra choice of the task group, e.g. ``servo3dof``) is
    recorded in ``run.json`` for reports.
    """
    if cfg.get("neat") is not None:  # the NEAT control (conf/experiment/neat.yaml)
        from eant_torch.controls.neat_search import train_neat

        return train_neat(cfg, run_dir, task_name=task_name)
    run_dir = Path(run_dir)
    overwrite = bool(cfg.get("overwrite", False))
    resuming = check_run_dir(run_dir, resume=cfg.get("resume"), overwrite=overwrite)
    check_run_config(cfg)
    state = None
    if resuming:
        saved = load_checkpoint(run_dir)
        if saved is None:
            raise CheckpointError(f"{run_dir / CHECKPOINT}: the checkpoint disappeared while the run started")
        state, saved_fingerprint = saved
        check_fingerprint(run_dir, saved_fingerprint, fingerprint(cfg))
        check_generation_resumable(run_dir, state.generation, cfg.generations)
    built = build(cfg)  # last of the checks: it may start an executor's workers
    # Every check is done: from here on the run writes.
    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    config_text = start_run_dir(run_dir, cfg, task_name=task_name, overwrite=overwrite)
    optimiser = built.exploiter.name
    reporters = [
        HistoryWriter(run_dir=run_dir),
        TensorBoardReporter(run_dir=run_dir, config_text=config_text, optimiser=optimiser),
        BestWriter(run_dir=run_dir, export=cfg.export),
        CheckpointWriter(run_dir=run_dir, fingerprint=fingerprint(cfg)),
        ProgressBars(generations=cfg.generations, enabled=cfg.progress,
                     exploitation_budget=built.exploiter.planned_generations()),
    ]
    exploration = Exploration(
        task=built.task, test_task=built.test_task, validation_task=built.validation_task,
        exploiter=built.exploiter, mutation=built.mutation,
        executor=built.executor, seed=cfg.seed, population=cfg.population, offspring=cfg.offspring,
        structural_mutation_probability=cfg.structural_mutation_probability,
        crossover_probability=cfg.crossover_probability,
        crossover=crossover_operator() if cfg.crossover_probability > 0 else None,
        output_activation=cfg.output_activation, initial_structure=built.initial_structure,
        selection=cfg.selection, clone_tolerance=cfg.clone_tolerance, max_fevals=cfg.max_fevals,
        halving=built.halving, reporters=reporters,
    )
    started = time.perf_counter()
    try:
        state = exploration.run(cfg.generations, state)
        if cfg.pruning is not None:
            from eant_torch.search.pruning import Pruner, prune_and_save

            prune_and_save(state.champion.genome, built.task, built.test_task, run_dir / "best_pruned.json",
                           pruner=Pruner(tolerance=float(cfg.pruning), seed=cfg.seed))
    finally:
        built.executor.close()
    print(summary(state, run_dir, time.perf_counter() - started, cfg.max_fevals), file=sys.stderr, flush=True)
    return state


def summary(state: ExplorationState, run_dir: Path, seconds: float, max_fevals: int | None = None, *,
            title: str = "EANT run summary") -> str:
    """The short table printed at the end of a run (``state``: anything with its ``champion`` and counters)."""
    best = state.champion
    test = "n/a" if best.test_fitness is None else f"{best.test_fitness:.4f}"
    validated = state.solved_by is None and best.validation_fitness is not None  # champion=validation
    label = ("champion fitness" if state.solved_by is not None
             else "champion's train fitness" if validated else "best train fitness")
    rows = [
        (label, f"{best.fitness:.4f}"),
        *([("its validation fitness", f"{best.validation_fitness:.4f}")] if validated else []),
        ("its test fitness", test),
        ("size", f"{len(best.genome)} weights, {best.genome.n_hidden} hidden, {best.genome.n_jumpers} jumpers"),
        ("generations", str(state.generation)),
        *([("solved by", f"member {state.solved_by} at fitness evaluation {state.fevals_at_solve:,}")]
          if state.solved_by is not None and state.fevals_at_solve is not None else []),
        ("fitness evaluations", f"{state.fevals:,}" + (f" (budget {max_fevals:,}: spent)" if max_fevals is not None
                                                        and state.fevals >= max_fevals else "")),
        ("wall time", f"{state.wall_seconds:.1f} s in all ({seconds:.1f} s in this session)"),
        ("artefacts", str(run_dir)),
        ("network", best.genome.render()[:100]),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(["", title, "-" * (width + 40)] + [f"{k:<{width}}  {v}" for k, v in rows])


def main(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None = None) -> int:
    """Run and turn configuration/checkpoint errors into one line on stderr (exit code 2)."""
    try:
        train(cfg, run_dir, task_name=task_name)
    except (ConfigError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except ExplorationError as error:
        if cfg.get("neat") is not None:
            from eant_torch.controls.neat_search import saved_generation

            generation = saved_generation(run_dir)
        else:
            try:
                saved = load_checkpoint(run_dir)
            except CheckpointError:
                saved = None
            generation = saved[0].generation if saved else None
        kept = "no checkpoint yet" if generation is None else f"the checkpoint of generation {generation} is intact"
        print(f"error: {error} ({kept} in {run_dir})", file=sys.stderr)
        return 1
    return 0
