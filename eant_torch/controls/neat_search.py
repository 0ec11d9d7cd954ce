"""The NEAT control: neat-python's NEAT on a task, with EANT's fitness, budget, seeds and run directory.

``python train.py +experiment=neat max_fevals=300000`` (``conf/experiment/neat.yaml``,
docs/neat.md). neat-python runs its own algorithm (``neat.Population``:
speciation, reproduction, stagnation, its standard settings in
``conf/neat/default.ini``); what is ours is the fitness: every genome of a
generation is converted into an EANT genome (:mod:`eant_torch.controls.neat_genome`)
and the whole generation is scored by the run's task in one call
(:mod:`eant_torch.genome.mixed`), the same fitness an EANT run optimises.
Each genome evaluation is one fitness evaluation; the run ends before a
generation that would take it past ``max_fevals``, or after ``generations``
generations after the first (generation 0 is the initial population). The
champion, the best genome so far, is scored on the test split whenever it
changes.

Randomness: neat-python draws from the module ``random``. The run keeps that
generator's state as its own: the state is seeded from ``seed`` and set
before each NEAT step, saved after it, and the state from before is put
back, so nothing else in the process shifts NEAT's stream (nor NEAT anyone
else's), and a resumed run continues it exactly.

Artefacts, as an EANT run's where they apply: ``config.yaml``, ``run.json``,
``neat.ini`` (the neat-python config the run used), ``history.jsonl`` (one
line per NEAT generation, appended), ``members.jsonl`` (one line per
champion: NEAT makes a population's worth of networks each generation and
only champions are tested), ``best.json``, TensorBoard scalars, and at the
end ``best_network.pt2`` and ``best_topology.png``. ``checkpoint.json``
(``neat-checkpoint/1``) is written atomically every ``checkpoint_every``
generations and at the end: the run's counters and champion, and neat-python's
state (population, species, innovation and id counters, the random state) as
a compressed pickle. A resumed run drops history lines past the checkpoint
and continues to the same result as an uninterrupted one (tested). Like any
pickle, a checkpoint runs code when loaded: resume only your own runs.
"""

from __future__ import annotations

import base64
import configparser
import gzip
import inspect
import io
import json
import math
import os
import pickle
import random
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import count
from pathlib import Path
from typing import Any

import neat
import numpy as np
import torch
from omegaconf import DictConfig

from eant_torch.run.checkpoint import (CHECKPOINT, CheckpointError, atomic_write_bytes, atomic_write_text,
                                      check_fingerprint)
from eant_torch.checks import check_int, is_int, is_real
from eant_torch.run.config import ConfigError, build_component, check
from eant_torch.search.exploration import ExplorationError, Member, evaluate_genome
from eant_torch.genome.linear import Genome, GenomeError
from eant_torch.controls.neat_genome import NEAT_ACTIVATIONS, LinearOutputGenome, to_genome
from eant_torch.genome.compiler import CompiledNetwork
from eant_torch.genome.mixed import NetworkBatch
from eant_torch.run.directory import check_generation_resumable, check_run_dir, start_run_dir
from eant_torch.run.reporters import add_png, export_champion, topology_png
from eant_torch.tasks.base import Task

DEFAULT_CONFIG_FILE = Path(__file__).resolve().parents[2] / "conf" / "neat" / "default.ini"
GENOME_SECTION = LinearOutputGenome.__name__
FORMAT = "neat-checkpoint/1"
NEAT_INI = "neat.ini"
HISTORY, MEMBERS, BEST = "history.jsonl", "members.jsonl", "best.json"
# Set by the run, not by the config file: (section, key) -> what sets it.
RUN_SET = {("NEAT", "pop_size"): "population", (GENOME_SECTION, "num_inputs"): "the task's inputs",
           (GENOME_SECTION, "num_outputs"): "the task's outputs"}


class NeatSettings:
    """The ``neat`` node of a run's config: the neat-python config file and the checkpoint interval.

    ``config_file``: a neat-python 2.0 config (``None``: ``conf/neat/default.ini``,
    its standard settings with bias fixed at 0); ``pop_size``, ``num_inputs``
    and ``num_outputs`` come from the run (``population``, the task), the seed
    from ``seed``. ``checkpoint_every``: generations between checkpoints (what one costs:
    docs/measurements.md); the result does not depend on it.
    """

    def __init__(self, *, config_file: str | None = None, checkpoint_every: int = 10):
        check_int("checkpoint_every", checkpoint_every, 1)
        self.config_file = DEFAULT_CONFIG_FILE if config_file in (None, "") else Path(config_file)
        if not self.config_file.is_file():
            raise ValueError(f"config_file {config_file!r}: no such file")
        self.checkpoint_every = int(checkpoint_every)

    def resolve(self, *, population: int, n_inputs: int, n_outputs: int) -> str:
        """The config file's text with the run's ``pop_size``, ``num_inputs`` and ``num_outputs``."""
        parser = configparser.ConfigParser()
        try:
            parser.read_string(self.config_file.read_text(), source=str(self.config_file))
        except (OSError, UnicodeDecodeError, configparser.Error) as error:
            raise ValueError(f"config_file {self.config_file}: {_first_line(error)}") from None
        for section in ("NEAT", GENOME_SECTION):
            if not parser.has_section(section):
                raise ValueError(f"config_file {self.config_file}: no [{section}] section (the genome section is "
                                 f"[{GENOME_SECTION}]: neat-python's DefaultGenome with linear outputs)")
        if parser.has_option("NEAT", "seed"):
            raise ValueError(f"config_file {self.config_file}: [NEAT] seed is the run's `seed`; drop it from the file")
        values = {("NEAT", "pop_size"): population, (GENOME_SECTION, "num_inputs"): n_inputs,
                  (GENOME_SECTION, "num_outputs"): n_outputs}
        for (section, key), value in values.items():
            if parser.has_option(section, key) and parser.get(section, key).strip() != str(value):
                raise ValueError(f"config_file {self.config_file}: [{section}] {key} = {parser.get(section, key)}, "
                                 f"but the run sets it from {RUN_SET[section, key]} ({value}); drop it from the file")
            parser.set(section, key, str(value))
        text = io.StringIO()
        parser.write(text)
        return text.getvalue()

    def load(self, text: str) -> neat.Config:
        """neat-python's config from :meth:`resolve`'s text, checked to stay in EANT's model class."""
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / NEAT_INI
            path.write_text(text)
            try:
                config = neat.Config(LinearOutputGenome, neat.DefaultReproduction, neat.DefaultSpeciesSet,
                                     neat.DefaultStagnation, str(path))
            except Exception as error:  # neat-python raises bare Exception, RuntimeError, NameError, ...
                raise ValueError(f"config_file {self.config_file}: {_first_line(error)}") from None
        if not config.no_fitness_termination:
            raise ValueError(f"config_file {self.config_file}: no_fitness_termination = False; the run ends on its "
                             "budget (max_fevals, generations), so it must be True")
        genome = config.genome_config
        for key in ("bias_init_mean", "bias_init_stdev", "bias_mutate_rate", "bias_replace_rate"):
            if getattr(genome, key) != 0:
                raise ValueError(f"config_file {self.config_file}: {key} = {getattr(genome, key)}; EANT neurons "
                                 "have no bias, so bias_init_mean, bias_init_stdev, bias_mutate_rate and "
                                 "bias_replace_rate must be 0")
        if not genome.feed_forward:
            raise ValueError(f"config_file {self.config_file}: feed_forward = False; the NEAT control is feed-forward")
        for key, allowed in (("activation", tuple(NEAT_ACTIVATIONS)), ("aggregation", ("sum",))):
            options = [*getattr(genome, f"{key}_options"), getattr(genome, f"{key}_default")]
            wrong = [o for o in options if o not in allowed and o not in ("random", "none")]
            if wrong:
                raise ValueError(f"config_file {self.config_file}: {key} {wrong[0]!r} has no EANT equivalent "
                                 f"(allowed: {', '.join(allowed)})")
        return config


def _first_line(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0]


# ------------------------------------------------------------------- state

def evaluate_genomes(task: Task, genomes: Sequence[Genome], *,
                     compiled: MutableMapping[bytes, CompiledNetwork] | None = None) -> np.ndarray:
    """Fitness ``[len(genomes)]`` (float64) of each genome's own weights on ``task``, in one ``task.evaluate`` call.

    ``compiled``: as for :meth:`NetworkBatch.of`.
    """
    batch = NetworkBatch.of(genomes, compiled=compiled)
    with torch.inference_mode():
        return task.evaluate(batch, batch.weights).to(torch.float64).numpy().copy()

@dataclass
class NeatState:
    """A NEAT run after its last complete generation (``generation``; -1 before the first)."""

    generation: int
    fevals: int
    wall_seconds: float
    champion: Member | None  # the best genome so far, as an EANT member (id: its neat-python key)
    members: int  # lines of members.jsonl: one per champion
    population: neat.Population  # the next generation, not yet evaluated
    random_state: Any  # neat-python's random state after the last generation
    solved_by: None = None  # (for training.summary: NEAT's runs here end on their budget)
    fevals_at_solve: None = None


@contextmanager
def _neat_random(state: Any) -> Iterator[list[Any]]:
    """Run the body with the module ``random`` at ``state``; yields a list whose item is the state after it."""
    outside = random.getstate()
    random.setstate(state)
    box = [state]
    try:
        yield box
        box[0] = random.getstate()
    finally:
        random.setstate(outside)


def _peek(owner: Any, name: str) -> int | None:
    """The next value of the ``itertools.count`` ``owner.name`` (None if unset), leaving the counter where it was."""
    counter = getattr(owner, name)
    if counter is None:
        return None
    value = next(counter)
    setattr(owner, name, count(value))
    return value


def snapshot(population: neat.Population, random_state: Any) -> bytes:
    """neat-python's state as a compressed pickle: what :func:`restore` needs to go on exactly.

    The id counters are saved as their next values (neat-python's own
    pickling of them advances them) and the innovation tracker with its numbers.
    """
    species = population.species
    data = {
        "generation": population.generation, "population": population.population,
        "species": species.species, "genome_to_species": species.genome_to_species,
        "best_genome": population.best_genome, "innovation_tracker": population.reproduction.innovation_tracker,
        "next_node": _peek(population.config.genome_config, "node_indexer"),
        "next_genome": _peek(population.reproduction, "genome_indexer"),
        "next_species": _peek(species, "indexer"), "random_state": random_state,
    }
    return gzip.compress(pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL), compresslevel=5)


def restore(config: neat.Config, blob: bytes) -> tuple[neat.Population, Any]:
    """The population and random state saved by :func:`snapshot`, with ``config`` (the same settings)."""
    data = pickle.loads(gzip.decompress(blob))
    genome_config = config.genome_config
    genome_config.node_indexer = None if data["next_node"] is None else count(data["next_node"])
    genome_config.innovation_tracker = data["innovation_tracker"]
    species = config.species_set_type(config.species_set_config, neat.reporting.ReporterSet())
    species.species, species.genome_to_species = data["species"], data["genome_to_species"]
    species.indexer = count(data["next_species"])
    population = neat.Population(config, (data["population"], species, data["generation"]))
    population.reproduction.genome_indexer = count(data["next_genome"])
    population.reproduction.innovation_tracker = data["innovation_tracker"]
    population.best_genome = data["best_genome"]
    return population, data["random_state"]


# -------------------------------------------------------------------- loop
class NeatControl:
    """NEAT (neat-python) on ``task`` through its fitness, one generation at a time (keyword-only configuration)."""

    def __init__(self, *, task: Task, config: neat.Config, seed: int, test_task: Task | None = None,
                 max_fevals: int | None = None,
                 on_generation: Callable[[NeatState, dict[str, Any], Member | None], None] | None = None):
        self.task, self.test_task, self.config, self.seed = task, test_task, config, seed
        self.max_fevals = max_fevals
        self.on_generation = on_generation  # called with (state, row, new champion or None) after each generation
        self._compiled: dict[bytes, CompiledNetwork] = {}  # the last generation's structures, compiled

    def start(self) -> NeatState:
        """Generation 0's population, from ``seed`` (``neat.Population(config, seed=seed)``)."""
        with _neat_random(random.getstate()) as after:
            population = neat.Population(self.config, seed=self.seed)
        return NeatState(generation=-1, fevals=0, wall_seconds=0.0, champion=None, members=0,
                         population=population, random_state=after[0])

    def budget_left(self, state: NeatState) -> bool:
        """Whether the next generation fits into ``max_fevals`` (always, without a budget)."""
        return self.max_fevals is None or state.fevals + len(state.population.population) <= self.max_fevals

    def run(self, generations: int, state: NeatState | None = None) -> NeatState:
        """Run until generation ``generations`` is complete or the budget is spent (resuming ``state``)."""
        state = self.start() if state is None else state
        while state.generation < generations and self.budget_left(state):
            state = self.next_generation(state)
        return state

    def next_generation(self, state: NeatState) -> NeatState:
        """Evaluate the population, then let neat-python reproduce and speciate (``Population.run(f, 1)``)."""
        start = time.perf_counter()
        population = state.population
        scored: dict[str, Any] = {}

        def fitness(genomes: list[tuple[int, Any]], config: neat.Config) -> None:
            converted = [to_genome(genome, config.genome_config) for _, genome in genomes]
            values = evaluate_genomes(self.task, converted, compiled=self._compiled)
            for (_, genome), value in zip(genomes, values):
                genome.fitness = float(value)
            scored.update(genomes=genomes, converted=converted, values=values,
                          species={key: population.species.get_species_id(key) for key, _ in genomes})

        with _neat_random(state.random_state) as after:
            try:
                population.run(fitness, 1)
            except neat.CompleteExtinctionException:
                raise ExplorationError(f"generation {state.generation + 1}: every species went extinct "
                                       "(neat-python's CompleteExtinctionException; reset_on_extinction = True "
                                       "starts a new population instead)") from None
            except RuntimeError as error:  # e.g. more species than the population can give min_species_size each
                raise ExplorationError(f"generation {state.generation + 1}: neat-python: {_first_line(error)}") from None
        population.reproduction.ancestors.clear()  # nothing reads it, and it grows by a generation each generation
        generation, values = state.generation + 1, scored["values"]
        best = int(np.argmax(values))  # the first best, as neat-python's best_genome
        champion, new = state.champion, None
        if champion is None or values[best] > champion.fitness:
            key, genome = scored["genomes"][best]
            converted = scored["converted"][best]
            test = evaluate_genome(self.test_task, converted) if self.test_task is not None else None
            new = champion = Member(
                id=int(key), genome=converted, fitness=float(values[best]), test_fitness=test, parent=None,
                born=generation, origin=f"neat genome {key}", fevals=1,
                stats={"species": int(scored["species"][key]), "nodes": len(genome.nodes),
                       "connections": sum(1 for c in genome.connections.values() if c.enabled)})
        seconds = time.perf_counter() - start
        new_state = NeatState(generation=generation, fevals=state.fevals + len(values),
                              wall_seconds=state.wall_seconds + seconds, champion=champion,
                              members=state.members + (new is not None), population=population,
                              random_state=after[0])
        row = history_row(new_state, values, n_species=len(set(scored["species"].values())), seconds=seconds)
        if self.on_generation is not None:
            self.on_generation(new_state, row, new)
        return new_state


def history_row(state: NeatState, values: np.ndarray, *, n_species: int, seconds: float) -> dict[str, Any]:
    """The ``history.jsonl`` line of a complete generation (EANT's keys where they apply)."""
    best = state.champion
    return {
        "generation": state.generation,
        "best_train": best.fitness,
        "mean_train": float(values.mean()),
        "best_test": best.test_fitness,
        "best_id": best.id,
        **{f"best_{k}": v for k, v in best.size.items()},
        "population": len(values),
        "species": n_species,
        "generation_best": float(values.max()),
        "fevals": state.fevals,
        "wall_seconds": round(state.wall_seconds, 3),
        "fevals_per_second": round(len(values) / seconds, 1) if seconds > 0 else None,
        "solved_by": None,
        "fevals_at_solve": None,
    }


# -------------------------------------------------------------- checkpoints
def save_checkpoint(run_dir: Path, state: NeatState, *, fingerprint: dict[str, Any]) -> None:
    """Write ``run_dir/checkpoint.json`` (``neat-checkpoint/1``) atomically."""
    blob = snapshot(state.population, state.random_state)
    payload = {"format": FORMAT, "fingerprint": fingerprint, "state": {
        "generation": state.generation, "fevals": state.fevals, "wall_seconds": state.wall_seconds,
        "members": state.members, "champion": state.champion.to_dict(),
        "neat": base64.b64encode(blob).decode("ascii")}}
    atomic_write_text(Path(run_dir) / CHECKPOINT, json.dumps(payload))


def load_checkpoint(run_dir: Path, config: neat.Config, fingerprint: dict[str, Any]) -> NeatState:
    """The state in ``run_dir/checkpoint.json``, checked field by field and against ``fingerprint``."""
    path = Path(run_dir) / CHECKPOINT
    advice = "restore it from a backup, or start afresh in another directory (or with overwrite=true)"
    try:
        payload = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise CheckpointError(f"{path}: corrupt checkpoint, not readable JSON ({_first_line(error)}); "
                              f"{advice}") from None
    found = payload.get("format") if isinstance(payload, dict) else None
    if found != FORMAT:
        whose = "an EANT run's" if found == "eant-checkpoint/1" else "not"
        raise CheckpointError(f"{path}: {whose} {found or 'a'} checkpoint; the NEAT control resumes only its own "
                              f"({FORMAT})")
    if not isinstance(payload.get("fingerprint"), dict):
        raise CheckpointError(f"{path}: corrupt checkpoint: checkpoint.fingerprint must be an object; {advice}")
    check_fingerprint(run_dir, payload["fingerprint"], fingerprint)
    data = payload.get("state")
    try:
        if not isinstance(data, dict):
            raise ValueError("checkpoint.state must be an object")
        for key, ok, wanted in (("generation", lambda v: is_int(v) and v >= 0, "an integer >= 0"),
                                ("fevals", lambda v: is_int(v) and v >= 1, "an integer >= 1"),
                                ("members", lambda v: is_int(v) and v >= 1, "an integer >= 1"),
                                ("wall_seconds", lambda v: is_real(v) and 0 <= v < math.inf, "a finite number >= 0"),
                                ("champion", lambda v: isinstance(v, dict), "an object"),
                                ("neat", lambda v: isinstance(v, str), "a string")):
            if key not in data:
                raise ValueError(f"state.{key} is missing")
            if not ok(data[key]):
                raise ValueError(f"state.{key} must be {wanted}, got {data[key]!r:.40}")
        try:
            champion = Member.from_dict(data["champion"])
        except (GenomeError, KeyError, TypeError) as error:
            raise ValueError(f"state.champion: {type(error).__name__}: {error}") from None
        try:
            population, random_state = restore(config, base64.b64decode(data["neat"], validate=True))
        except Exception as error:  # anything unpickling a damaged blob raises
            raise ValueError(f"state.neat: cannot restore neat-python's state ({type(error).__name__}: "
                             f"{_first_line(error)})") from None
    except ValueError as error:
        raise CheckpointError(f"{path}: corrupt checkpoint: {error}; {advice}") from None
    return NeatState(generation=data["generation"], fevals=data["fevals"], wall_seconds=float(data["wall_seconds"]),
                     champion=champion, members=data["members"], population=population, random_state=random_state)


def saved_generation(run_dir: Path) -> int | None:
    """The generation of the NEAT checkpoint in ``run_dir`` (None if there is none, or not a NEAT one)."""
    try:
        payload = json.loads((Path(run_dir) / CHECKPOINT).read_text())
        generation = payload["state"]["generation"] if payload.get("format") == FORMAT else None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, KeyError, TypeError, AttributeError):
        return None
    return generation if is_int(generation) else None


# ---------------------------------------------------------------- artefacts
def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines(keepends=True) if path.exists() else []


def check_lines(run_dir: Path, state: NeatState) -> None:
    """``history.jsonl`` and ``members.jsonl`` hold at least the lines the checkpoint counts (CheckpointError)."""
    for name, n in ((HISTORY, state.generation + 1), (MEMBERS, state.members)):
        found = len(_lines(run_dir / name))
        if found < n:
            raise CheckpointError(f"{run_dir / name}: {found} lines, but the checkpoint counts {n}; restore the "
                                  "file, or start afresh (overwrite=true)")


def _keep_lines(path: Path, n: int) -> None:
    """Cut ``path`` to its first ``n`` lines (those the checkpoint counts)."""
    lines = _lines(path)
    if len(lines) > n:
        atomic_write_text(path, "".join(lines[:n]))


class NeatArtefacts:
    """The run directory's files during a NEAT run: the loop's ``on_generation`` and its end.

    ``history.jsonl`` and ``members.jsonl`` are appended (a run has many
    generations) and synced before each checkpoint; ``best.json`` follows
    the champion; ``checkpoint.json`` every ``checkpoint_every`` generations
    (0, then every ``checkpoint_every``-th) and at the end, with the exported
    network and the topology picture.
    """

    def __init__(self, *, run_dir: Path, fingerprint: dict[str, Any], config_text: str, checkpoint_every: int,
                 export: bool = True, progress: bool = True, max_fevals: int | None = None, stream: Any = None):
        self.run_dir, self.fingerprint, self.config_text = Path(run_dir), fingerprint, config_text
        self.checkpoint_every, self.export, self.max_fevals = checkpoint_every, export, max_fevals
        self.progress, self.stream = progress, stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar, self.last_line, self.saved = None, 0.0, -1
        self.history = self.members = self.writer = None

    def start(self, state: NeatState | None) -> None:
        """Open the files; a resumed run first drops the lines past its checkpoint."""
        from torch.utils.tensorboard import SummaryWriter

        history, members = self.run_dir / HISTORY, self.run_dir / MEMBERS
        if state is None:
            history.write_text("")
            members.write_text("")
        else:
            _keep_lines(history, state.generation + 1)
            _keep_lines(members, state.members)
            self.saved = state.generation
            self._line(f"resuming after generation {state.generation} (best train {state.champion.fitness:.4f})")
        self.history, self.members = open(history, "a"), open(members, "a")
        # purge_step drops the events a killed run wrote past its checkpoint
        self.writer = SummaryWriter(str(self.run_dir / "tensorboard"),
                                    purge_step=None if state is None else state.generation + 1)
        if state is None:
            self.writer.add_text("config", "```\n" + self.config_text + "\n```", 0)

    def __call__(self, state: NeatState, row: dict[str, Any], new: Member | None) -> None:
        self.history.write(json.dumps(row) + "\n")
        if new is not None:
            self.members.write(json.dumps(new.record()) + "\n")
            new.genome.save(self.run_dir / BEST, record=new.record(), generation=state.generation)
        step, add = state.generation, self.writer.add_scalar
        add("fitness/best_train", row["best_train"], step)
        add("fitness/mean_train", row["mean_train"], step)
        add("fitness/generation_best", row["generation_best"], step)
        if row["best_test"] is not None:
            add("fitness/best_test", row["best_test"], step)
        for key in ("weights", "hidden", "jumpers"):
            add(f"topology/{key}", row[f"best_{key}"], step)
        add("neat/species", row["species"], step)
        add("neat/population", row["population"], step)
        add("perf/fevals", row["fevals"], step)
        add("perf/wall_seconds", row["wall_seconds"], step)
        if row["fevals_per_second"] is not None:
            add("perf/fevals_per_second", row["fevals_per_second"], step)
        if state.generation % self.checkpoint_every == 0:
            self.checkpoint(state)
        self._progress(state, row)

    def checkpoint(self, state: NeatState) -> None:
        """Sync the appended files and TensorBoard, then write ``checkpoint.json``."""
        for handle in (self.history, self.members):
            handle.flush()
            os.fsync(handle.fileno())
        self.writer.flush()
        save_checkpoint(self.run_dir, state, fingerprint=self.fingerprint)
        self.saved = state.generation

    def end(self, state: NeatState) -> None:
        """The last checkpoint, the exported network, the topology picture; close everything."""
        if self.bar is not None:
            self.bar.close()
        if state.champion is not None:
            if self.saved != state.generation:
                self.checkpoint(state)
            if self.export:
                export_champion(state.champion, self.run_dir / "best_network.pt2")
            png = topology_png(state.champion, label="NEAT genome")
            if png is not None:
                atomic_write_bytes(self.run_dir / "best_topology.png", png)
                add_png(self.writer, "topology/best_network", png, state.generation)
        self.close()

    def close(self) -> None:
        for handle in (self.history, self.members):
            if handle is not None:
                handle.close()
        if self.writer is not None:
            self.writer.close()
        self.history = self.members = self.writer = None

    def _progress(self, state: NeatState, row: dict[str, Any]) -> None:
        """A tqdm bar over the fitness evaluations on a terminal; elsewhere a line every 10 s."""
        if not self.progress:
            return
        if self.tty:
            if self.bar is None:
                from tqdm import tqdm

                self.bar = tqdm(total=self.max_fevals, initial=state.fevals - row["population"], unit="fevals",
                                desc="NEAT", file=self.stream, leave=False, dynamic_ncols=True)
            self.bar.set_postfix(generation=state.generation, best=f"{row['best_train']:.4f}",
                                 species=row["species"], refresh=False)
            self.bar.update(row["population"])
        elif time.monotonic() - self.last_line >= 10.0:
            self.last_line = time.monotonic()
            test = "" if row["best_test"] is None else f"  test {row['best_test']:.4f}"
            self._line(f"generation {state.generation}: best train {row['best_train']:.4f}{test}"
                       f"  mean {row['mean_train']:.4f}  species {row['species']}  weights {row['best_weights']}"
                       f"  hidden {row['best_hidden']}  fevals {row['fevals']:,}  {row['wall_seconds']:.1f}s")

    def _line(self, text: str) -> None:
        if self.progress:
            print(text, file=self.stream, flush=True)


# --------------------------------------------------------------- the run
def fingerprint(cfg: DictConfig, config_text: str) -> dict[str, Any]:
    """What determines a NEAT run's result: the run's keys (as EANT's), the neat-python config's text."""
    from eant_torch.run.training import fingerprint as run_fingerprint

    items = run_fingerprint(cfg)
    items["neat"] = {"_target_": cfg.neat._target_}  # the file's path and the checkpoint interval do not count
    items["neat_ini"] = config_text
    return items


class NeatSearch:
    """The NEAT control as a :class:`~eant_torch.run.search.Search` (``train.py`` picks it for a ``neat`` node)."""

    name = "neat"

    def train(self, cfg: DictConfig, run_dir: Path, *, task_name: str | None = None) -> NeatState:
        return train_neat(cfg, run_dir, task_name=task_name)

    def saved_generation(self, run_dir: Path) -> int | None:
        return saved_generation(run_dir)


def train_neat(cfg: DictConfig, run_dir: str | Path, *, task_name: str | None = None) -> NeatState:
    """Run (or resume) the NEAT control described by ``cfg`` in ``run_dir`` (every check before any write)."""
    from eant_torch.run.training import summary

    run_dir = Path(run_dir)
    overwrite = bool(cfg.get("overwrite", False))
    resuming = check_run_dir(run_dir, resume=cfg.get("resume"), overwrite=overwrite)
    check(cfg)
    settings = build_component(cfg, "neat")
    task = build_component(cfg, "task")
    test_task = None
    if "split" in inspect.signature(type(task)).parameters:
        test_task = build_component(cfg, "task", split="test")
    try:
        config_text = settings.resolve(population=cfg.population, n_inputs=task.n_inputs, n_outputs=task.n_outputs)
        config = settings.load(config_text)
    except ValueError as error:
        raise ConfigError(f"neat: {error}") from None
    smallest = max(config.reproduction_config.min_species_size, config.reproduction_config.elitism)
    if cfg.population < smallest:
        raise ConfigError(f"population={cfg.population} is less than one NEAT species (min_species_size and "
                          f"elitism make it {smallest} in {settings.config_file})")
    if cfg.max_fevals is not None and cfg.max_fevals < cfg.population:
        raise ConfigError(f"max_fevals={cfg.max_fevals} is less than one NEAT generation (population="
                          f"{cfg.population} evaluations)")
    items = fingerprint(cfg, config_text)
    state = None
    if resuming:
        state = load_checkpoint(run_dir, config, items)
        check_generation_resumable(run_dir, state.generation, cfg.generations)
        check_lines(run_dir, state)
    # Every check is done: from here on the run writes.
    if cfg.torch_threads is not None:
        torch.set_num_threads(cfg.torch_threads)
    yaml_text = start_run_dir(run_dir, cfg, task_name=task_name, overwrite=overwrite)
    (run_dir / NEAT_INI).write_text(config_text)
    artefacts = NeatArtefacts(run_dir=run_dir, fingerprint=items, config_text=f"{yaml_text}\n# {NEAT_INI}\n"
                              f"{config_text}", checkpoint_every=settings.checkpoint_every, export=cfg.export,
                              progress=cfg.progress, max_fevals=cfg.max_fevals)
    control = NeatControl(task=task, test_task=test_task, config=config, seed=cfg.seed, max_fevals=cfg.max_fevals,
                          on_generation=artefacts)
    started = time.perf_counter()
    artefacts.start(state)
    try:
        state = control.run(cfg.generations, state)
        artefacts.end(state)
    finally:
        artefacts.close()
    if cfg.pruning is not None:
        from eant_torch.search.pruning import Pruner, prune_and_save

        prune_and_save(state.champion.genome, task, test_task, run_dir / "best_pruned.json",
                       pruner=Pruner(tolerance=float(cfg.pruning), seed=cfg.seed))
    print(summary(state, run_dir, time.perf_counter() - started, cfg.max_fevals, title="NEAT run summary"),
          file=sys.stderr, flush=True)
    return state


