"""``eant_torch.evolve(task, **options)``: one call that runs EANT on a task and returns its result.

``task`` is any of:

- a task config name (``"servo3dof"``, ``"double_pole_nv"``: ``conf/task/``);
- a Gymnasium environment id (``"CartPole-v1"``), an environment instance, or a
  factory (a class or function returning a fresh instance): a
  :class:`~eant_torch.tasks.gym.GymTask` whose spaces set the network's inputs and
  outputs, its episodes seeded from the run's ``seed``;
- a task object (:class:`~eant_torch.tasks.base.Task`: ``n_inputs``, ``n_outputs``,
  ``evaluate(net, W) -> [P]``), e.g. an :class:`~eant_torch.tasks.function.FunctionTask`.

``options`` are the command line's keys (``max_fevals=``, ``seed=``,
``population=``, ``exploitation={"sigma0": 0.3}`` or ``**{"exploitation.sigma0": 0.3}``,
``exploitation="es"`` to choose a group, ``experiment="eant_plus"``), composed with
Hydra's compose API from the repository's ``conf/`` exactly as ``train.py`` composes
its overrides, then checked by the same checks; a bad one is one :class:`ConfigError`
naming it, raised before any work.

A task object passed in is injected, not instantiated: the config is composed
as for any run, its ``task`` node replaced by a description of the object
(its class, and the fitness function's or environment's name: what
``config.yaml`` records and a resume compares), and the run's other components are
built from the config beside the object. An environment instance or factory
is built into a ``GymTask`` with the options of ``conf/task/gym.yaml``
(``task.episodes=``, ``task.max_episode_steps=``, ...).

Without ``run_dir`` nothing is written anywhere (no run directory, no
TensorBoard, no temporary files). With ``run_dir`` the run holds the directory's
lock (:func:`~eant_torch.run.directory.claim_run_dir`), writes every artefact there
as ``train.py`` does and resumes a checkpoint found there.
"""

from __future__ import annotations

import contextlib
import inspect
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf, open_dict

from eant_torch.checks import is_int, is_real
from eant_torch.genome.compiler import CompiledNetwork, compile_genome
from eant_torch.genome.linear import Genome, minimal
from eant_torch.run.config import (GROUPS, ConfigError, check, precheck, register_resolvers,
                                   register_schemas)
from eant_torch.run.directory import claim_run_dir
from eant_torch.run.reporters import close_bars
from eant_torch.run.training import (Built, build, exploration, interrupted_line, prune, reporters,
                                     resumable_state, saved_generation)
from eant_torch.search.exploration import ExplorationState, Member
from eant_torch.tasks.base import Task
from eant_torch.tasks.function import FunctionTask

CONF = Path(__file__).resolve().parents[2] / "conf"


@dataclass(frozen=True)
class Result:
    """What :func:`evolve` returns: the champion and the run's record."""

    champion: Member  # genome, fitness, test_fitness (tasks with a test split), validation_fitness
    fevals: int  # fitness evaluations spent
    generations: int  # the last complete exploration generation (0: the initial exploitation)
    history: list[dict[str, Any]]  # the per-generation rows (history.jsonl's)
    run_dir: Path | None  # where the artefacts are, None when nothing was written
    state: ExplorationState  # the whole final state (population, lineage), as a checkpoint holds it
    pruned: Genome | None = None  # the pruned champion (option pruning=)

    @property
    def genome(self) -> Genome:
        return self.champion.genome

    @property
    def fitness(self) -> float:
        return self.champion.fitness

    def network(self, *, dtype: torch.dtype = torch.float32) -> CompiledNetwork:
        """The champion compiled (``net(x)``: ``x [B, n_inputs] -> [B, n_outputs]``)."""
        return compile_genome(self.champion.genome, dtype=dtype)


@dataclass(frozen=True)
class _Choice:
    """How the ``task`` argument enters the run."""

    overrides: tuple[str, ...]  # overrides choosing (and seeding) the task group
    name: str | None  # run.json's task name (a conf/task name), None for an object
    task: Task | None = None  # a task object passed in
    env: Any = None  # an environment instance or factory, built into a GymTask
    run_seeds_episodes: bool = False  # a Gymnasium task whose options leave its episode seed to the run's seed


def evolve(task: Any, *, run_dir: str | Path | None = None, progress: bool = True, **options: Any) -> Result:
    """Run EANT on ``task`` with ``options`` (see the module docstring); the same seed, the same champion.

    ``progress``: bars on a terminal (one line a generation elsewhere); False silences them.
    Ctrl-C prints where the last generation is saved and raises ``KeyboardInterrupt``.
    """
    if run_dir is None and options.get("resume") not in (None, ""):
        run_dir = options["resume"]
    if run_dir is not None:
        run_dir = Path(run_dir)
        if options.get("resume") not in (None, "") and Path(options["resume"]).resolve() != run_dir.resolve():
            raise ConfigError(f"resume={options['resume']} but run_dir={run_dir}: a run resumes in its own directory")
    choice = _task_choice(task, options)
    cfg = compose_config([*choice.overrides, *options_to_overrides({**options, "progress": bool(progress)})])
    if cfg.get("neat") is not None:
        raise ConfigError("experiment=neat: evolve runs EANT; run the NEAT control with python train.py +experiment=neat")
    if choice.run_seeds_episodes:
        cfg.task.seed = cfg.seed
    user_task = _inject(cfg, choice)
    check(cfg)
    if user_task is not None:
        _probe(user_task)
    with _claimed(run_dir, cfg):  # the directory is this run's alone from before its checkpoint is read
        state = resumable_state(cfg, run_dir) if run_dir is not None else None
        built = build(cfg, task=user_task)
        threads = torch.get_num_threads()
        try:
            if cfg.torch_threads is not None:
                torch.set_num_threads(cfg.torch_threads)
            state, pruned = _run(cfg, built, state, run_dir, choice.name)
        finally:
            torch.set_num_threads(threads)
    return Result(champion=state.champion, fevals=state.fevals, generations=state.generation,
                  history=list(state.history), run_dir=run_dir, state=state, pruned=pruned)


# ------------------------------------------------------------------ the task
def _task_choice(task: Any, options: Mapping[str, Any]) -> _Choice:
    """Which config task (or object) ``task`` is; a clear error for anything else."""
    from eant_torch.tasks import gym
    from eant_torch.tasks.registry import task_names

    if isinstance(task, str):
        if task in task_names():
            return _Choice(overrides=(f"task={task}",), name=task)
        if gym.gymnasium is not None and task in gym.gymnasium.registry:
            return _Choice(overrides=("task=gym", f"task.env_id={_literal('task', task)}"), name="gym",
                           run_seeds_episodes=_run_seeds_episodes(options))
        gym_hint = "" if gym.gymnasium is not None else " (Gymnasium ids need the gym extra)"
        raise ConfigError(f"task={task!r}: neither a task config ({', '.join(task_names())}) "
                          f"nor a registered Gymnasium environment id{gym_hint}")
    if isinstance(task, Task):
        _no_task_options(options, type(task).__name__)
        return _Choice(overrides=(), name=None, task=task)
    if gym.is_env(task) or (isinstance(task, type) and gym.gymnasium is not None
                            and issubclass(task, gym.gymnasium.Env)):
        return _Choice(overrides=("task=gym",), name=None, env=task, run_seeds_episodes=_run_seeds_episodes(options))
    if callable(task):
        required = _required_parameters(task)
        if required:
            raise ConfigError(f"task={_name(task)} is a plain function; wrap a fitness function in "
                              "eant_torch.FunctionTask(fitness, n_inputs=..., n_outputs=...)")
        return _Choice(overrides=("task=gym",), name=None, env=task,  # a factory of environments
                       run_seeds_episodes=_run_seeds_episodes(options))
    raise ConfigError(f"task={task!r}: expected a task config name, a Gymnasium id or environment, a Task "
                      "(n_inputs, n_outputs, evaluate(net, weights)) or an eant_torch.FunctionTask")


def _run_seeds_episodes(options: Mapping[str, Any]) -> bool:
    """Whether the run's seed seeds a Gymnasium task's episodes: unless ``options`` set ``task.seed``."""
    task = options.get("task")
    return not ("task.seed" in options or (isinstance(task, Mapping) and "seed" in task))


def _required_parameters(fn: Any) -> list[str]:
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return []
    return [p.name for p in parameters if p.default is p.empty
            and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def _no_task_options(options: Mapping[str, Any], what: str) -> None:
    for key in options:
        if key == "task" or key.startswith("task."):
            raise ConfigError(f"{key}: the task is a {what} object passed to evolve; set its options on the object")


def _name(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', type(obj).__qualname__)}"


def _inject(cfg: DictConfig, choice: _Choice) -> Task | None:
    """The task object of the run (built from an environment), its description put in ``cfg.task``."""
    if choice.task is None and choice.env is None:
        return None
    if choice.env is not None:
        from eant_torch.tasks.gym import GymTask, describe_env

        node = OmegaConf.to_container(cfg.task, resolve=True)
        kwargs = {k: v for k, v in node.items() if k not in ("_target_", "env_id", "env")}
        try:
            task = GymTask(env=choice.env, **kwargs)
        except (TypeError, ValueError) as error:
            raise ConfigError(f"task: {error}") from None
        description = {"_target_": _name(GymTask), "env": describe_env(choice.env), **kwargs}
    else:
        task = choice.task
        description = {"_target_": _name(type(task)), "n_inputs": int(task.n_inputs),
                       "n_outputs": int(task.n_outputs)}
        if isinstance(task, FunctionTask):
            description["fitness"] = task.name
    with open_dict(cfg):
        cfg.task = description
    return task


def _probe(task: Task) -> None:
    """Evaluate the zero minimal network on ``task`` once, so that a fitness of the wrong shape is
    one clear error before the run starts."""
    for name in ("n_inputs", "n_outputs"):
        value = getattr(task, name)
        if not is_int(value) or value < 1:
            raise ConfigError(f"task.{name} must be an integer >= 1, got {value!r}")
    genome = minimal(int(task.n_inputs), int(task.n_outputs))
    weights = torch.zeros(2, len(genome), dtype=torch.float32)
    with torch.inference_mode():
        try:
            fitness = torch.as_tensor(task.evaluate(compile_genome(genome), weights))
        except ValueError as error:
            raise ConfigError(f"task: {error}") from None
    if tuple(fitness.shape) != (2,):
        raise ConfigError(f"task: evaluate returned shape {list(fitness.shape)} for weights [2, {len(genome)}]; "
                          "it must return one fitness per weight row, shape [2]")


# ---------------------------------------------------------------- the config
def compose_config(overrides: Sequence[str]) -> DictConfig:
    """``conf/config.yaml`` composed with ``overrides`` as ``train.py`` composes the command line's
    (and refused as it refuses them: one :class:`ConfigError` naming the key)."""
    register_schemas()
    register_resolvers()
    try:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            return compose("config", overrides=list(overrides))
    except Exception:  # noqa: BLE001 - Hydra's and OmegaConf's refusals: the CLI's check names the key
        precheck(str(CONF), list(overrides))
        raise


def options_to_overrides(options: Mapping[str, Any]) -> list[str]:
    """``evolve``'s keyword options as Hydra overrides (``experiment`` as ``+experiment=``)."""
    overrides = []
    for key, value in options.items():
        if key.split(".")[0] == "hydra":
            raise ConfigError(f"{key}: Hydra's own keys are not options of evolve (the run directory is run_dir=)")
        if key == "experiment":
            if not isinstance(value, str):
                raise ConfigError(f"experiment must be the name of a conf/experiment/ file, got {value!r}")
            overrides.append(f"+experiment={value}")
        elif key in GROUPS and isinstance(value, Mapping):
            overrides.extend(f"{key}.{k}={_literal(f'{key}.{k}', v)}" for k, v in value.items())
        elif key in GROUPS and isinstance(value, str):
            overrides.append(f"{key}={value}")
        else:
            overrides.append(f"{key}={_literal(key, value)}")
    return overrides


def _literal(key: str, value: Any) -> str:
    """``value`` in Hydra's override grammar."""
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if is_int(value):
        return str(int(value))
    if is_real(value):
        return repr(float(value))
    if isinstance(value, (str, Path)):
        return "'" + str(value).replace("\\", "\\\\").replace("'", "\\'") + "'"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_literal(key, v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ",".join(f"{k}:{_literal(f'{key}.{k}', v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"{key}: {value!r} is not a config value (a number, string, bool, None, list or dict)")


# ------------------------------------------------------------------- the run
def _claimed(run_dir: Path | None, cfg: DictConfig) -> contextlib.AbstractContextManager[Any]:
    """The run directory's lock (:func:`~eant_torch.run.directory.claim_run_dir`); nothing without one."""
    if run_dir is None:
        return contextlib.nullcontext()
    return claim_run_dir(run_dir, resume=cfg.get("resume"), overwrite=bool(cfg.get("overwrite", False)))


def _run(cfg: DictConfig, built: Built, state: ExplorationState | None, run_dir: Path | None,
         task_name: str | None) -> tuple[ExplorationState, Genome | None]:
    try:
        loop = exploration(cfg, built, reporters(cfg, built, run_dir, task_name))
        try:
            state = loop.run(cfg.generations, state)
        except KeyboardInterrupt:
            with _sigint_ignored():
                close_bars()
                resume = f"evolve(<the same task and options>, run_dir={str(run_dir)!r})"
                print(interrupted_line(run_dir, resume, generation=saved_generation(run_dir)),
                      file=sys.stderr, flush=True)
            raise
        return state, prune(cfg, built, state, run_dir)
    finally:
        with _sigint_ignored():
            built.executor.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """A further Ctrl-C waits while the interrupted run reports and releases its workers (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
