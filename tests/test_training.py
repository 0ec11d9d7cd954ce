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

from eant_torch.genome import Genome

ROOT = Path(__file__).resolve().parent.parent
TINY = ["generations=2", "population=4", "exploitation.max_generations=30"]
VOLATILE = {"wall_seconds", "fevals_per_second"}


def train(run_dir: Path, *overrides: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
    command = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run_dir}", *overrides]
    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    if check and result.returncode != 0:
        raise AssertionError(f"train.py failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


def history(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]


def stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in VOLATILE} for row in rows]


@pytest.mark.parametrize("experiment", ["eant_original", "cmaes_few", "cmaes_many"])
def test_each_experiment_leaves_every_artefact(tmp_path: Path, experiment: str) -> None:
    run_dir = tmp_path / experiment
    result = train(run_dir, f"+experiment={experiment}", *TINY)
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
    assert "config" in "".join(events.Tags()["tensors"]) or events.Tags().get("text") is not None
    assert events.Tags()["images"], "no topology picture"


@pytest.mark.parametrize("backend", ["torch", "pycma"])
def test_killed_run_resumes_to_the_same_result(tmp_path: Path, backend: str) -> None:
    overrides = ["+experiment=cmaes_few", "generations=3", "population=4", "exploitation.max_generations=60",
                 f"exploitation.backend={backend}"]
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
    assert len(history(killed)) < 4

    result = train(killed, *overrides)
    assert "resuming after generation" in result.stderr
    assert stable(history(killed)) == stable(history(reference))
    assert Genome.load(killed / "best.json") == Genome.load(reference / "best.json")


def test_resume_refuses_a_different_configuration(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    train(run_dir, "+experiment=cmaes_few", "generations=0", "population=2", "exploitation.max_generations=10")
    result = train(run_dir, "+experiment=cmaes_few", "generations=0", "population=2",
                   "exploitation.max_generations=10", "seed=5", check=False)
    assert result.returncode == 2
    assert "seed" in result.stderr and "cannot resume" in result.stderr


def test_corrupt_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.json").write_text('{"format": "eant-checkpoint/1", "state": {')
    result = train(run_dir, "generations=0", "population=2", "exploitation.max_generations=5", check=False)
    assert result.returncode == 2
    assert "corrupt checkpoint" in result.stderr
    assert result.stderr.strip().count("\n") == 0, result.stderr


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("population=-3", "population must be >= 1"),
        ("generations=-1", "generations must be >= 0"),
        ("structural_mutation_probability=1.5", "structural_mutation_probability must be a probability"),
        ("mutation.input_fraction=2", "input_fraction"),
        ("mutation.p_add_forward=-0.1", "p_add_forward"),
        ("+exploitation.sigma_zero=1", "exploitation.sigma_zero: unknown key"),
        ("+task.colour=red", "task.colour: unknown key"),
        ("exploitation.runs=0", "runs"),
    ],
)
def test_bad_config_values_stop_with_one_line(tmp_path: Path, override: str, message: str) -> None:
    result = train(tmp_path / "run", override, check=False, timeout=120)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr, result.stderr
    assert result.stderr.strip().count("\n") == 0, result.stderr
    assert not (tmp_path / "run" / "history.jsonl").exists()


@pytest.mark.parametrize(("override", "message"), [("+colour=red", "colour: unknown top-level key"),
                                                   ("colour=red", "colour")])
def test_unknown_top_level_key_is_refused(tmp_path: Path, override: str, message: str) -> None:
    result = train(tmp_path / "run", override, check=False, timeout=120)
    assert result.returncode != 0
    assert message in result.stderr
