"""One training run from a composed Hydra config: build, resume, explore, summarise.

``train.py`` is a thin Hydra entry point around :func:`train`. The run
directory (:mod:`eant_torch.run.directory`), every config value and the checkpoint
to resume are checked before the first file is written, so a bad value stops
the run at once with one :class:`~eant_torch.run.config.ConfigError` or
:class:`~eant_torch.run.checkpoint.CheckpointError` line.
"""

from __future__ import annotations

import inspect
import shlex
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from eant_torch.run.checkpoint import CHECKPOINT, CheckpointError, check_fingerprint, load_checkpoint
from eant_torch.run.config import ConfigError, build_component, check, halving_config
from eant_torch.executors import Executor
from eant_torch.exploitation.base import Exploiter
from eant_torch.genome.linear import Genome
from eant_torch.search.exploration import (Exploration, ExplorationError, ExplorationState, InitialStructure,
                                           Mutator, Reporter)
from eant_torch.search.halving import Halving, Pausable
from eant_torch.run.search import RunState, Search
from eant_torch.run.reporters import (BestWriter, CheckpointWriter, HistoryWriter, ProgressBars,
                                     TensorBoardReporter, close_bars)
from eant_torch.tasks.base import Task
from eant_torch.tasks.servo_scene import TEST_SPLITS
from eant_torch.run.directory import check_generation_resumable, check_run_dir, claim_run_dir, start_run_dir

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


def build(cfg: DictConfig, *, task: Task | None = None) -> Built:
    """Build every component from the checked ``cfg`` (raises :class:`ConfigError`); ``task``: a task
    object that stands in for the config's (the library's :func:`~eant_torch.run.evolve.evolve`)."""
    exploiter = build_component(cfg, "exploitation")
    mutation = build_component(cfg, "mutation")
    test_task = validation_task = None
    if task is None:
        task = build_component(cfg, "task")
        has_splits = "split" in inspect.signature(type(task)).parameters
    else:  # a task object passed in comes without its other splits
        has_splits = False
    task_class = type(task)
    if has_splits:
        test_task = build_component(cfg, "task", split=TEST_SPLITS.get(cfg.task.get("split", "train"), "test"))
    if cfg.champion == "validation":
        if not has_splits:
            raise ConfigError(f"champion=validation: the task {task_class.__name__} has no validation split")
        validation_task = build_component(cfg, "task", split="validation")
    try:
        exploiter.check_task(task)
    except ValueError as error:
        raise ConfigError(f"exploitation.{error}") from None
    halving = build_halving(cfg.halving, exploiter)
    executor = build_component(cfg, "executor")
    initial_structure = build_component(cfg, "initial_structure")
    return Built(task=task, test_task=test_task, validation_task=validation_task, exploiter=exploiter,
                 mutation=mutation, executor=executor, initial_structure=initial_structure, halving=halving)


def build_halving(node: DictConfig | None, exploiter: Exploiter) -> Halving | None:
    """``halving`` (null, or ``{rung: R, eta: E}``) for ``exploiter`` (raises :class:`ConfigError`)."""
    if node is None:
        return None
    if not isinstance(exploiter, Pausable):
        raise ConfigError(f"halving needs an exploitation whose runs can pause (CMA-ES), not {type(exploiter).__name__}")
    halving = halving_config(node)
    try:
        return Halving(rung=halving.rung, eta=float(halving.eta))
    except ValueError as error:
        raise ConfigError(str(error)) from None


def crossover_operator():
    from eant_torch.genome.crossover import crossover

    return crossover


class EANT:
    """EANT's exploration as a :class:`~eant_torch.run.search.Search` (the default search of a run)."""

    name = "eant"

    def train(self, cfg: DictConfig, run_dir: Path, *, task_name: str | None = None) -> ExplorationState:
        return _train_eant(cfg, run_dir, task_name=task_name)

    def saved_generation(self, run_dir: Path) -> int | None:
        return saved_generation(run_dir)


def train(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None = None,
          search: Search | None = None) -> RunState:
    """Run (or resume) ``search`` (EANT by default) as ``cfg`` describes it, in ``run_dir``.

    ``task_name`` (the Hydra choice of the task group, e.g. ``servo3dof``) is
    recorded in ``run.json`` for reports.
    """
    search = EANT() if search is None else search
    if cfg.get("neat") is not None and isinstance(search, EANT):
        raise ConfigError("neat: the config is the NEAT control's; run it with train.py, or pass "
                          "search=eant_torch.controls.neat_search.NeatSearch()")
    run_dir = Path(run_dir)
    # the directory is this run's alone (a lock file) from before its checkpoint is read to the end
    with claim_run_dir(run_dir, resume=cfg.get("resume"), overwrite=bool(cfg.get("overwrite", False))):
        return search.train(cfg, run_dir, task_name=task_name)


def _train_eant(cfg: DictConfig, run_dir: Path, *, task_name: str | None) -> ExplorationState:
    """:func:`train` of an EANT run, in a run directory this process holds (:func:`claim_run_dir`)."""
    check(cfg)
    state = resumable_state(cfg, run_dir)
    built = build(cfg)  # last of the checks: it may start an executor's workers
    # Every check is done: from here on the run writes.
    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    started = time.perf_counter()
    try:
        state = exploration(cfg, built, reporters(cfg, built, run_dir, task_name)).run(cfg.generations, state)
        prune(cfg, built, state, run_dir)
    finally:
        built.executor.close()
    print(summary(state, run_dir, time.perf_counter() - started, cfg.max_fevals), file=sys.stderr, flush=True)
    return state


def resumable_state(cfg: DictConfig, run_dir: Path) -> ExplorationState | None:
    """The checkpoint in ``run_dir`` to resume, checked against ``cfg``; None to start afresh."""
    if not check_run_dir(run_dir, resume=cfg.get("resume"), overwrite=bool(cfg.get("overwrite", False))):
        return None
    saved = load_checkpoint(run_dir)
    if saved is None:
        raise CheckpointError(f"{run_dir / CHECKPOINT}: the checkpoint disappeared while the run started")
    state, saved_fingerprint = saved
    check_fingerprint(run_dir, saved_fingerprint, fingerprint(cfg))
    check_generation_resumable(run_dir, state.generation, cfg.generations)
    return state


def reporters(cfg: DictConfig, built: Built, run_dir: Path | None, task_name: str | None) -> list[Reporter]:
    """The run's reporters; with no ``run_dir`` only the progress bars (nothing is written)."""
    bars = ProgressBars(generations=cfg.generations, enabled=cfg.progress, max_fevals=cfg.max_fevals,
                        exploitation_budget=built.exploiter.planned_generations())
    if run_dir is None:
        return [bars]
    config_text = start_run_dir(run_dir, cfg, task_name=task_name, overwrite=bool(cfg.get("overwrite", False)))
    return [  # in this order: TensorBoard (a resume purges its steps past the checkpoint), the checkpoint,
        # then the files made from it (a resume rewrites them from the checkpoint): never ahead of it
        TensorBoardReporter(run_dir=run_dir, config_text=config_text, optimiser=built.exploiter.name),
        CheckpointWriter(run_dir=run_dir, fingerprint=fingerprint(cfg)),
        HistoryWriter(run_dir=run_dir),
        BestWriter(run_dir=run_dir, export=cfg.export),
        bars,
    ]


def exploration(cfg: DictConfig, built: Built, reporters: Sequence[Reporter]) -> Exploration:
    """The exploration loop that ``cfg`` describes, on the built components."""
    return Exploration(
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


def prune(cfg: DictConfig, built: Built, state: ExplorationState, run_dir: Path | None) -> Genome | None:
    """With ``pruning`` set, the champion pruned within that tolerance (saved as ``best_pruned.json``)."""
    if cfg.pruning is None:
        return None
    from eant_torch.search.pruning import Pruner, prune_and_save

    pruner = Pruner(tolerance=float(cfg.pruning), seed=cfg.seed)
    if run_dir is None:
        return pruner.prune(state.champion.genome, built.task).genome
    prune_and_save(state.champion.genome, built.task, built.test_task, run_dir / "best_pruned.json", pruner=pruner)
    return Genome.load(run_dir / "best_pruned.json")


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
        ("wall time", f"{state.wall_seconds:.1f} s in all ({seconds:.1f} s in this process)"),
        ("artefacts", str(run_dir)),
        ("network", best.genome.render()[:100]),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(["", title, "-" * (width + 40)] + [f"{k:<{width}}  {v}" for k, v in rows])


def main(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None = None,
         overrides: Sequence[str] = (), search: Search | None = None) -> int:
    """Run and turn errors into one line on stderr: configuration/checkpoint errors exit 2, a failed job 1,
    Ctrl-C 130 (with the command that continues the run; ``overrides``: the command line's)."""
    search = EANT() if search is None else search
    ours = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if ours:
        signal.signal(signal.SIGINT, _interrupt_once)
    try:
        return _main(cfg, run_dir, task_name=task_name, overrides=overrides, search=search)
    finally:  # the caller gets its Ctrl-C back; after a Ctrl-C a second one stays ignored while the process exits
        if ours and signal.getsignal(signal.SIGINT) is _interrupt_once:
            signal.signal(signal.SIGINT, signal.default_int_handler)


def _main(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None, overrides: Sequence[str],
          search: Search) -> int:
    try:
        train(cfg, run_dir, task_name=task_name, search=search)
    except KeyboardInterrupt:
        close_bars()
        kept = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in ("resume", "overwrite")]
        command = shlex.join(["python", "train.py", *kept, f"resume={run_dir}"])
        print(interrupted_line(Path(run_dir), command, generation=search.saved_generation(Path(run_dir))),
              file=sys.stderr, flush=True)
        return 130
    except (ConfigError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except ExplorationError as error:
        generation = search.saved_generation(Path(run_dir))
        kept = "no checkpoint yet" if generation is None else f"the checkpoint of generation {generation} is intact"
        print(f"error: {error} ({kept} in {run_dir})", file=sys.stderr)
        return 1
    return 0


def _interrupt_once(signum: int, frame: Any) -> None:
    """Ctrl-C: stop the run; a second Ctrl-C while it stops is ignored, so the saved generation stays as it is."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def saved_generation(run_dir: str | Path | None) -> int | None:
    """The last complete generation of the EANT checkpoint in ``run_dir`` (None if there is none)."""
    if run_dir is None:
        return None
    try:
        saved = load_checkpoint(run_dir)
    except CheckpointError:
        saved = None
    return saved[0].generation if saved else None


def interrupted_line(run_dir: Path | None, resume_with: str, *, generation: int | None = None) -> str:
    """The one line an interrupted run prints: what is saved where, and how to continue it."""
    if run_dir is None:
        return "interrupted: nothing is saved (the run has no run directory)"
    if generation is None:
        return f"interrupted: no generation saved yet in {run_dir}"
    return f"interrupted: generation {generation} is saved in {run_dir}; continue with: {resume_with}"
