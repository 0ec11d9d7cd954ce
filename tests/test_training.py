"""Smoke tests of the real entry point (``train.py``) with tiny budgets, resume and config errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from eant_torch.genome.linear import Genome
from runs import TINY as TINY_RUN
from runs import composed, refusal, train_py

ROOT = Path(__file__).resolve().parent.parent
TINY = ["generations=2", "population=4", "exploitation.max_generations=30"]
VOLATILE = {"wall_seconds", "fevals_per_second"}


def train(run_dir: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    """``train.py`` in ``run_dir`` (in this process: :func:`runs.train_py`)."""
    result = train_py(f"hydra.run.dir={run_dir}", *overrides)
    if check and result.returncode != 0:
        raise AssertionError(f"train.py failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


def history(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]


def stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in rows]


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["eant_original", pytest.param("cmaes_few", marks=pytest.mark.compiled),
                                        "cmaes_many"])
def test_each_experiment_leaves_every_artefact(tmp_path: Path, experiment: str) -> None:
    run_dir = tmp_path / experiment
    budget = ["population=2"] + ([
        "exploitation.generations=5", "exploitation.runs=1", "exploitation.population_factor=2"] if experiment == "eant_original" else [])
    result = train(run_dir, f"+experiment={experiment}", *TINY, *budget)
    assert "EANT run summary" in result.stderr
    rows = history(run_dir)
    assert [r["generation"] for r in rows] == [0, 1, 2]
    best = [r["best_train"] for r in rows]
    assert all(b2 >= b1 for b1, b2 in zip(best, best[1:])), best
    assert rows[-1]["fevals"] > rows[0]["fevals"] > 0
    assert rows[-1]["best_test"] is not None
    assert best[-1] > -0.85  # better than not moving, even with this budget
    genome = Genome.load(run_dir / "best.json")
    assert genome.n_inputs == 10 and genome.n_outputs == 3
    assert (run_dir / "best_network.pt2").stat().st_size > 0
    assert (run_dir / "best_topology.png").stat().st_size > 0
    assert (run_dir / "config.yaml").read_text().count("experiment: " + experiment) == 1
    assert json.loads((run_dir / "checkpoint.json").read_text())["state"]["generation"] == 2
    events = EventAccumulator(str(run_dir / "tensorboard")).Reload()
    tags = set(events.Tags()["scalars"])
    optimiser = "es" if experiment == "eant_original" else "cmaes"
    for tag in ("fitness/best_train", "fitness/mean_train", "fitness/best_test", "topology/weights",
                "topology/hidden", f"{optimiser}/generations", f"{optimiser}/fevals", "perf/fevals_per_second",
                "perf/wall_seconds"):
        assert tag in tags, (tag, sorted(tags))
    assert [e.step for e in events.Scalars("fitness/best_train")] == [0, 1, 2]
    assert "config/text_summary" in events.Tags()["tensors"]
    assert events.Tags()["images"], "no topology picture"


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["cholesky"])  # the other backends' paused state: tests/test_halving.py
def test_killed_run_resumes_to_the_same_result(tmp_path: Path, backend: str) -> None:
    overrides = ["+experiment=cmaes_few", "generations=2", "population=2", "exploitation.max_generations=20",
                 f"exploitation.backend={backend}", "export=false"]
    reference = tmp_path / "reference"
    train(reference, *overrides)

    killed = tmp_path / "killed"
    command = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={killed}", *overrides]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    checkpoint = killed / "checkpoint.json"
    while time.time() < deadline and process.poll() is None:
        if checkpoint.exists() and json.loads(checkpoint.read_text())["state"]["generation"] >= 1:
            break
        time.sleep(0.05)
    assert process.poll() is None, "the run finished before it could be killed"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert len(history(killed)) < 3

    result = train(killed, *overrides)
    assert "resuming after generation" in result.stderr
    assert stable(history(killed)) == stable(history(reference))
    assert Genome.load(killed / "best.json") == Genome.load(reference / "best.json")


def test_resume_refuses_a_different_configuration(tmp_path: Path, capsys) -> None:
    from eant_torch.run.training import main

    run_dir = tmp_path / "run"
    base = ["+experiment=cmaes_few", "generations=0", "population=2", "exploitation.max_generations=10",
            "progress=false", "export=false"]
    assert main(composed(*base), run_dir) == 0
    capsys.readouterr()
    assert main(composed(*base, "seed=5"), run_dir) == 2
    err = capsys.readouterr().err
    assert "seed" in err and "cannot resume" in err and err.strip().count("\n") == 0, err


def test_corrupt_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.json").write_text('{"format": "eant-checkpoint/1", "state": {')
    result = train(run_dir, "generations=0", "population=2", "exploitation.max_generations=5", check=False)
    assert result.returncode == 2
    assert "corrupt checkpoint" in result.stderr
    assert "overwrite=true" in result.stderr and "move it away" not in result.stderr  # no advice that loses data
    assert result.stderr.strip().count("\n") == 0, result.stderr


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("population=-3", "population must be an integer >= 1"),
        ("offspring=0", "offspring must be an integer >= 1"),
        ("champion=test", "champion must be one of"),
        ("champion=validation task=double_pole", "champion=validation: the task PoleTask has no validation split"),
        ("generations=-1", "generations must be an integer >= 0"),
        ("structural_mutation_probability=1.5", "structural_mutation_probability must be a number in [0, 1]"),
        ("mutation.input_fraction=2", "input_fraction"),
        ("mutation.p_add_forward=-0.1", "p_add_forward"),
        ("+exploitation.sigma_zero=1", "exploitation.sigma_zero: unknown key"),
        ("+task.colour=red", "task.colour: unknown key"),
        ("exploitation.runs=0", "runs"),
        ("halving={rung:0}", "halving.rung must be an integer >= 1"),
        ("exploitation.keep=5", "exploitation.keep must be an integer in [1, runs=3]"),
        ("exploitation.subsample=100000000", "exploitation.subsample must be an integer in [1, 1023]"),
        ("population=abc", "population: Value 'abc'"),
        ("exploitation.window=x", "exploitation.window: Value 'x'"),
        ("exploitation=es halving={rung:5}", "halving needs an exploitation whose runs can pause"),
        ("+colour=red", "colour: unknown top-level key"),
        ("colour=red", "colour"),
    ],
)
def test_bad_config_values_stop_with_one_line(tmp_path: Path, override: str, message: str, capsys) -> None:
    """In process, as train.py runs them: Hydra's composition (precheck), then the run's own checks."""
    err = refusal(tmp_path / "run", [*TINY_RUN, *override.split(" ")], capsys)
    assert message in err, err
    assert err.strip().count("\n") == 0, err
    assert not (tmp_path / "run" / "history.jsonl").exists()


@pytest.mark.parametrize(("override", "message"), [
    ("population=abc", "error: population: Value 'abc'"),  # refused as Hydra composes the config
    ("exploitation.keep=5", "error: exploitation.keep must be an integer in [1, runs=3]"),  # as the run builds it
])
def test_train_py_refuses_a_bad_value_in_one_line(tmp_path: Path, override: str, message: str) -> None:
    result = train(tmp_path / "run", override, check=False)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and result.stderr.strip().count("\n") == 0, result.stderr
    assert not (tmp_path / "run" / "history.jsonl").exists()


# ------------------------------------------------------- damaged checkpoints, in-process through main()
FAST = ["+experiment=cmaes_few", "population=2", "exploitation.max_generations=5", "progress=false",
        "export=false", "task.compiled=false"]


def valid_state(generation: int = 1):
    from eant_torch.search.exploration import ExplorationState, Member
    from eant_torch.genome.linear import minimal

    member = Member(id=0, genome=minimal(10, 3), fitness=-0.5, test_fitness=-0.6, parent=None, born=0,
                    origin="minimal", fevals=10)
    rows = [{"generation": g, "best_train": -0.5} for g in range(generation + 1)]
    return ExplorationState(generation=generation, population=[member], next_member_id=1, next_neuron_id=3,
                            fevals=10, wall_seconds=1.0, history=rows, lineage=[member.record()])


def _set_state(key, value):
    return lambda payload: payload["state"].__setitem__(key, value)


def _set_member(key, value):
    return lambda payload: payload["state"]["population"][0].__setitem__(key, value)


DAMAGED = {
    # name: (damage to a valid payload, words the one-line error must hold)
    "generation_text": (_set_state("generation", "two"), "state.generation must be an integer >= 0, got 'two'"),
    "generation_negative": (_set_state("generation", -5), "state.generation must be an integer >= 0, got -5"),
    "population_empty": (_set_state("population", []), "state.population is empty"),
    "population_not_a_list": (_set_state("population", {}), "state.population must be a list"),
    "fitness_text": (_set_member("fitness", "x"), "state.population[0].fitness must be a number, got 'x'"),
    "member_id_float": (_set_member("id", 0.5), "state.population[0].id must be an integer >= 0"),
    "genome_damaged": (lambda p: p["state"]["population"][0]["genome"]["genes"][1].update(input=99),
                       "state.population[0].genome: gene 1: input index 99 out of range"),
    "next_member_id_missing": (lambda p: p["state"].pop("next_member_id"), "state.next_member_id is missing"),
    "next_neuron_id_reused": (_set_state("next_neuron_id", 2), "state.next_neuron_id is 2, not above"),
    "history_short": (_set_state("history", []), "state.history has 0 rows, expected 2"),
    "solved_by_stranger": (_set_state("solved_by", 7), "state.solved_by is 7, not a member"),
    "wall_seconds_negative": (_set_state("wall_seconds", -1.0), "state.wall_seconds must be a finite number >= 0"),
    "fingerprint_missing": (lambda p: p.pop("fingerprint"), "checkpoint.fingerprint is missing"),
}


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("name", sorted(DAMAGED))
def test_damaged_checkpoint_fields_are_one_line_naming_the_field(tmp_path: Path, name: str, capsys) -> None:
    from eant_torch.run.checkpoint import save_checkpoint
    from eant_torch.run.training import fingerprint, main

    cfg = composed(*FAST, "generations=2")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    save_checkpoint(run_dir, valid_state(), fingerprint=fingerprint(cfg))
    payload = json.loads((run_dir / "checkpoint.json").read_text())
    damage, words = DAMAGED[name]
    damage(payload)
    (run_dir / "checkpoint.json").write_text(json.dumps(payload))
    before = _snapshot(run_dir)
    assert main(cfg, run_dir) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"error: {run_dir / 'checkpoint.json'}: corrupt checkpoint"), err
    assert words in err, err
    assert _snapshot(run_dir) == before


def test_checkpoint_beyond_the_configured_generations_is_refused(tmp_path: Path, capsys) -> None:
    from eant_torch.run.checkpoint import save_checkpoint
    from eant_torch.run.training import fingerprint, main

    cfg = composed(*FAST, "generations=2")
    save_checkpoint(tmp_path, valid_state(generation=5), fingerprint=fingerprint(cfg))
    before = _snapshot(tmp_path)
    assert main(cfg, tmp_path) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "state.generation is 5, beyond generations=2" in err, err
    assert _snapshot(tmp_path) == before


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "ray"])
def test_multirun_runs_every_seed_with_the_launcher(tmp_path: Path, launcher: str) -> None:
    pytest.importorskip(f"hydra_plugins.hydra_{launcher}_launcher", reason=f"hydra-{launcher}-launcher not installed")
    command = [sys.executable, str(ROOT / "train.py"), "-m", "seed=0,1", f"hydra/launcher={launcher}",
               f"hydra.sweep.dir={tmp_path}", "hydra.sweep.subdir=seed${seed}", "generations=0", *FAST]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    for seed in (0, 1):
        assert [row["generation"] for row in history(tmp_path / f"seed{seed}")] == [0]
        assert json.loads((tmp_path / f"seed{seed}" / "run.json").read_text())["seed"] == seed


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")))
def test_every_experiment_composes_and_builds_its_operators(experiment: str) -> None:
    from hydra.utils import instantiate

    cfg = composed(f"+experiment={experiment}")
    assert cfg.experiment == experiment  # run.json names it
    mutation, exploitation = instantiate(cfg.mutation), instantiate(cfg.exploitation)
    if experiment == "eant_plus_pole":
        assert mutation.self_recurrent and exploitation.runs == 1 and not exploitation.count_start
        assert not exploitation.inherit_weights and exploitation.sigma0 == 0.5  # docs/results/pole.md
    if experiment == "eant_plus":  # the settings docs/results/search/ measured as eant_plus
        assert (mutation.new_neurons, mutation.into_outputs, exploitation.window, cfg.halving.rung) == (10, True, 1000, 200)
        assert cfg.champion == "validation"
        assert mutation.p_add_forward == mutation.p_remove_forward == 0.0  # one hidden layer


def test_main_gives_the_callers_ctrl_c_back(tmp_path: Path, capsys) -> None:
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("this test process does not handle Ctrl-C by default")
    assert "population must be an integer >= 1" in refusal(tmp_path / "run", [*TINY_RUN, "population=-3"], capsys)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_run_on_hard_train_reports_its_test_fitness_on_the_hard_split() -> None:
    from eant_torch.run.training import build

    built = build(composed("task=servo6dof", "task.split=hard_train", "task.compiled=false"))
    assert (built.task.split, built.test_task.split) == ("hard_train", "hard")
