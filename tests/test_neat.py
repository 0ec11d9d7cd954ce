"""The NEAT control: genome conversion, batched evaluation, the run's artefacts, seeds, resume and config errors."""

from __future__ import annotations

import json
import random
from pathlib import Path

import neat
import numpy as np
import pytest
import torch
from reference import step
from runs import run_cli, train_py

from eant_torch.search.exploration import evaluate_genome
from eant_torch.genome.linear import Genome
from eant_torch.controls.neat_search import NeatSearch, NeatSettings
from eant_torch.controls.neat_genome import ConversionError, LinearOutputGenome, to_genome
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.servo import ServoTask

ROOT = Path(__file__).resolve().parent.parent
VOLATILE = {"wall_seconds", "fevals_per_second"}
# A quick NEAT run: 20 genomes a generation, the eager servo kernel (no compile at start-up).
FAST = ["+experiment=neat", "population=20", "max_fevals=200", "progress=false", "export=false",
        "task.compiled=false"]


def neat_config(tmp_path: Path, *, n_inputs: int, n_outputs: int, population: int, **changes: str) -> neat.Config:
    """conf/neat/default.ini for a task of this size, with ``changes`` to its [LinearOutputGenome] section."""
    text = (ROOT / "conf" / "neat" / "default.ini").read_text()
    for key, value in changes.items():
        lines = [line for line in text.splitlines() if not line.startswith(f"{key} ")]
        text = "\n".join(lines).replace("[LinearOutputGenome]\n", f"[LinearOutputGenome]\n{key} = {value}\n")
    path = tmp_path / "neat.ini"
    path.write_text(text)
    settings = NeatSettings(config_file=str(path))
    return settings.load(settings.resolve(population=population, n_inputs=n_inputs, n_outputs=n_outputs))


def evolved(config: neat.Config, generations: int, seed: int = 0) -> list:
    """Every genome of ``generations`` NEAT generations whose fitness rewards growing (hidden nodes, jumpers)."""
    seen = []

    def fitness(genomes, _config) -> None:
        for _, genome in genomes:
            genome.fitness = len(genome.nodes) + random.random()
            seen.append(genome)

    state = random.getstate()
    try:
        neat.Population(config, seed=seed).run(fitness, generations)
    finally:
        random.setstate(state)
    return seen


def neat_outputs(genome, config: neat.Config, x: np.ndarray) -> np.ndarray:
    net = neat.nn.FeedForwardNetwork.create(genome, config)
    return np.array([net.activate(list(row)) for row in x])


# ------------------------------------------------------------ conversion
@pytest.mark.parametrize("variant", ["standard", "mixed"])
def test_conversion_computes_what_neat_python_computes(tmp_path: Path, variant: str) -> None:
    changes = {} if variant == "standard" else {  # every activation we map, responses other than 1
        "activation_options": "tanh sigmoid identity", "activation_mutate_rate": "0.3",
        "response_mutate_rate": "0.5", "response_mutate_power": "0.5"}
    config = neat_config(tmp_path, n_inputs=4, n_outputs=2, population=30, **changes)
    x = np.random.default_rng(1).normal(size=(16, 4))
    shared = dangling = disabled = 0
    for genome in evolved(config, generations=25)[::3]:
        converted = to_genome(genome, config.genome_config)
        expected = neat_outputs(genome, config, x)
        ours = compile_genome(converted, dtype=torch.float64)(torch.tensor(x)).numpy()
        np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(step(converted, x)[0], expected, rtol=1e-12, atol=1e-12)  # the stack machine
        assert converted.n_outputs == 2 and not converted.has_recurrence
        shared += converted.n_jumpers > 0  # a hidden node with several readers: once as a neuron, then jumpers
        dangling += converted.n_neurons < len(genome.nodes)  # nodes that reach no output are dropped
        disabled += any(not c.enabled for c in genome.connections.values())
    assert shared and dangling and disabled, (shared, dangling, disabled)


def test_conversion_places_a_shared_node_once_and_drops_what_reaches_no_output(tmp_path: Path) -> None:
    config = neat_config(tmp_path, n_inputs=2, n_outputs=2, population=2)
    gc = config.genome_config
    genome = LinearOutputGenome(7)
    for key, activation in ((0, "identity"), (1, "identity"), (5, "tanh"), (6, "tanh"), (8, "tanh")):
        genome.nodes[key] = gc.node_gene_type(key)
        genome.nodes[key].init_attributes(gc)
        genome.nodes[key].activation = activation
    connections = [((-1, 5), 0.5, True), ((5, 0), 2.0, True), ((5, 1), -1.0, True), ((-2, 1), 0.25, True),
                   ((-1, 0), 3.0, False),  # disabled
                   ((-2, 6), 1.5, True),  # node 6 feeds nothing: dropped
                   ((8, 1), 4.0, True)]  # node 8 has no inputs: tanh(0) = 0, kept as a neuron with no inputs
    for number, (key, weight, enabled) in enumerate(connections):
        gene = gc.connection_gene_type(key, innovation=number)
        gene.init_attributes(gc)
        gene.weight, gene.enabled = weight, enabled
        genome.connections[key] = gene
    converted = to_genome(genome, gc)
    assert converted.render(weights=True) == "N0:1 N5:2 I0:1.25 N1:1 I1:0.25 JF5:-1 N8:4"  # 0.5 x 2.5 (tanh(2.5 z))
    x = np.random.default_rng(0).normal(size=(8, 2))
    np.testing.assert_allclose(step(converted, x)[0], neat_outputs(genome, config, x), rtol=1e-12, atol=1e-12)


def test_conversion_refuses_a_bias_and_foreign_activations(tmp_path: Path) -> None:
    config = neat_config(tmp_path, n_inputs=3, n_outputs=1, population=5)
    genome = evolved(config, generations=1)[0]
    genome.nodes[0].bias = 0.5
    with pytest.raises(ConversionError, match="node 0 of genome .* has bias 0.5; EANT neurons have none"):
        to_genome(genome, config.genome_config)
    genome.nodes[0].bias, genome.nodes[0].activation = 0.0, "relu"
    with pytest.raises(ConversionError, match="activation 'relu'"):
        to_genome(genome, config.genome_config)


# ------------------------------------------------------------------ runs
def composed(*overrides: str):
    from hydra import compose, initialize_config_dir

    from eant_torch.run.config import register_resolvers, register_schemas

    register_schemas()
    register_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def run(run_dir: Path, *overrides: str) -> None:
    from eant_torch.run.training import train

    train(composed(*FAST, *overrides), run_dir, task_name="servo3dof", search=NeatSearch())


def rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def stable(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in history]


@pytest.mark.slow
def test_a_short_run_writes_every_artefact(tmp_path: Path, capsys) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run(tmp_path, "export=true")
    assert "NEAT run summary" in capsys.readouterr().err
    history = rows(tmp_path / "history.jsonl")
    assert [r["generation"] for r in history] == list(range(10))  # 10 x 20 evaluations: the budget
    assert history[-1]["fevals"] == 200 and all(r["population"] == 20 for r in history)
    best = [r["best_train"] for r in history]
    assert best == sorted(best) and best[-1] > -0.85  # never worse, and better than not moving
    assert json.loads((tmp_path / "run.json").read_text()) == {"experiment": "neat", "task": "servo3dof", "seed": 0}
    assert "experiment: neat" in (tmp_path / "config.yaml").read_text()
    assert "pop_size = 20" in (tmp_path / "neat.ini").read_text()
    champion = Genome.load(tmp_path / "best.json")
    record = json.loads((tmp_path / "best.json").read_text())["record"]
    assert evaluate_genome(ServoTask(dof=3, compiled=False), champion) == history[-1]["best_train"]
    assert evaluate_genome(ServoTask(dof=3, split="test", compiled=False), champion) == history[-1]["best_test"]
    assert record["id"] == history[-1]["best_id"]
    members = rows(tmp_path / "members.jsonl")
    assert [m["fitness"] for m in members] == sorted(set(best)) and members[-1] == record
    checkpoint = json.loads((tmp_path / "checkpoint.json").read_text())
    assert checkpoint["format"] == "neat-checkpoint/1" and checkpoint["state"]["generation"] == 9
    for name in ("best_network.pt2", "best_topology.png"):
        assert (tmp_path / name).stat().st_size > 0
    events = EventAccumulator(str(tmp_path / "tensorboard")).Reload()
    assert [e.step for e in events.Scalars("fitness/best_train")] == list(range(10))
    assert {"fitness/best_test", "neat/species", "perf/fevals_per_second"} <= set(events.Tags()["scalars"])


def test_the_same_seed_gives_the_same_run(tmp_path: Path) -> None:
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        run(tmp_path / name, f"seed={seed}")
    a, b, c = (stable(rows(tmp_path / name / "history.jsonl")) for name in "abc")
    assert a == b and a != c
    assert (tmp_path / "a" / "best.json").read_text() == (tmp_path / "b" / "best.json").read_text()


def test_a_crashed_run_resumes_to_the_same_result(tmp_path: Path, monkeypatch) -> None:
    from eant_torch.controls.neat_search import NeatArtefacts

    run(tmp_path / "reference", "neat.checkpoint_every=100")
    write = NeatArtefacts.__call__

    class Killed(Exception):
        pass

    def crash_after_generation_6(self, state, row, new):
        write(self, state, row, new)
        if state.generation == 6:
            raise Killed  # as a kill: the last checkpoint is the one of generation 4

    monkeypatch.setattr(NeatArtefacts, "__call__", crash_after_generation_6)
    with pytest.raises(Killed):
        run(tmp_path / "crashed", "neat.checkpoint_every=4")
    assert len(rows(tmp_path / "crashed" / "history.jsonl")) == 7
    monkeypatch.setattr(NeatArtefacts, "__call__", write)
    run(tmp_path / "crashed", "neat.checkpoint_every=4")
    for name in ("history.jsonl", "members.jsonl"):
        assert stable(rows(tmp_path / "crashed" / name)) == stable(rows(tmp_path / "reference" / name)), name
    assert (tmp_path / "crashed" / "best.json").read_text() == (tmp_path / "reference" / "best.json").read_text()


def test_resume_refuses_another_seed_and_a_larger_budget_continues(tmp_path: Path, capsys) -> None:
    from eant_torch.run.training import main

    run(tmp_path, "max_fevals=100")
    capsys.readouterr()
    assert main(composed(*FAST, "seed=3"), tmp_path, search=NeatSearch()) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cannot resume with a different configuration (seed:" in err, err
    run(tmp_path, "max_fevals=200")
    assert [r["generation"] for r in rows(tmp_path / "history.jsonl")] == list(range(10))


@pytest.mark.parametrize(("checkpoint", "words"), [
    ({"format": "eant-checkpoint/1", "fingerprint": {}, "state": {}}, "an EANT run's eant-checkpoint/1 checkpoint"),
    ("damaged blob", "corrupt checkpoint: state.neat: cannot restore neat-python's state"),
])
def test_a_checkpoint_the_neat_control_cannot_use_is_one_line(tmp_path: Path, checkpoint, words, capsys) -> None:
    from eant_torch.run.training import main

    if checkpoint == "damaged blob":
        run(tmp_path, "max_fevals=40")
        payload = json.loads((tmp_path / "checkpoint.json").read_text())
        payload["state"]["neat"] = payload["state"]["neat"][:100]
        checkpoint = payload
    (tmp_path / "checkpoint.json").write_text(json.dumps(checkpoint))
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(composed(*FAST), tmp_path, search=NeatSearch()) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and words in err, err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


BAD = {
    "max_fevals=10": "max_fevals=10 is less than one NEAT generation (population=20 evaluations)",
    "neat.config_file=nowhere.ini": "neat.config_file 'nowhere.ini': no such file",
    "neat.checkpoint_every=0": "neat.checkpoint_every must be an integer >= 1, got 0",
    "exploitation=es": "exploitation: EANT's, not used by the NEAT control",
    "selection=legacy": "selection=legacy: EANT's, not used by the NEAT control",
    "offspring=3": "offspring=3: EANT's, not used by the NEAT control",
    "champion=validation": "champion=validation: EANT's, not used by the NEAT control",
    "population=0": "population must be an integer >= 1, got 0",
    "population=1": "population=1 is less than one NEAT species (min_species_size and elitism make it 2",
}
BAD_INI = {
    "bias_init_stdev = 1.0": "bias_init_stdev = 1.0; EANT neurons have no bias",
    "activation_options = tanh relu": "activation 'relu' has no EANT equivalent",
    "pop_size = 99": "[NEAT] pop_size = 99, but the run sets it from population (20); drop it from the file",
    "[DefaultGenome]": "no [LinearOutputGenome] section",
    "weight_init_mean = oops": "weight_init_mean",
    "no_fitness_termination = False": "no_fitness_termination = False; the run ends on its budget",
}


@pytest.mark.parametrize("override", sorted(BAD))
def test_a_bad_config_is_one_line_before_any_file(tmp_path: Path, override: str, capsys) -> None:
    from eant_torch.run.training import main

    assert main(composed(*FAST, override), tmp_path / "run", search=NeatSearch()) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and BAD[override] in err, err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("line", sorted(BAD_INI))
def test_a_bad_neat_config_file_is_one_line_before_any_file(tmp_path: Path, line: str, capsys) -> None:
    from eant_torch.run.training import main

    text = (ROOT / "conf" / "neat" / "default.ini").read_text()
    key = line.split(" =")[0]
    if line.startswith("["):
        text = text.replace("[LinearOutputGenome]", line)
    elif key in ("pop_size", "no_fitness_termination"):
        text = "\n".join(row for row in text.splitlines() if not row.startswith(key + " "))
        text = text.replace("[NEAT]\n", f"[NEAT]\n{line}\n")
    else:
        text = "\n".join(row for row in text.splitlines() if not row.startswith(key + " "))
        text = text.replace("[LinearOutputGenome]\n", f"[LinearOutputGenome]\n{line}\n")
    (tmp_path / "bad.ini").write_text(text)
    assert main(composed(*FAST, f"neat.config_file={tmp_path / 'bad.ini'}"), tmp_path / "run", search=NeatSearch()) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and BAD_INI[line] in err, err
    assert not (tmp_path / "run").exists()


@pytest.mark.float_bits
@pytest.mark.slow
def test_train_py_runs_the_neat_experiment_and_evaluate_reads_its_champion(tmp_path: Path) -> None:
    result = train_py(f"hydra.run.dir={tmp_path}", "+experiment=neat", "export=false", "max_fevals=1500",
                      "progress=false", "task.compiled=false")
    assert result.returncode == 0, result.stderr
    assert "NEAT run summary" in result.stderr
    last = rows(tmp_path / "history.jsonl")[-1]
    assert (last["generation"], last["fevals"]) == (9, 1500)
    result = run_cli("evaluate", str(tmp_path / "best.json"), "--task", "servo3dof", "--split", "test", "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["fitness"] == pytest.approx(last["best_test"], rel=1e-12)


def test_a_neat_python_error_names_the_generation_and_the_checkpoint_kept(tmp_path: Path, monkeypatch,
                                                                         capsys) -> None:
    from eant_torch.run.training import main

    evolve = neat.Population.run

    def failing(self, fitness, n=None):
        if self.generation == 3:
            raise RuntimeError("Configuration conflict: population size 20 is less than ...\n(details)")
        return evolve(self, fitness, n)

    monkeypatch.setattr(neat.Population, "run", failing)
    assert main(composed(*FAST, "neat.checkpoint_every=2"), tmp_path, search=NeatSearch()) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == (f"error: generation 3: neat-python: Configuration conflict: population size 20 is less than ... "
                   f"(the checkpoint of generation 2 is intact in {tmp_path})"), err
