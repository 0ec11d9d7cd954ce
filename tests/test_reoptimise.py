"""The re-optimisation command (the paper's Fig. 7 experiment) on a small 3 DOF network."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from eant_torch.search.exploration import evaluate_genome
from eant_torch.genome.linear import Genome, minimal
from eant_torch.cli.reoptimise import Progress, grow, main, reoptimise
from eant_torch.tasks import servo_kernel
from eant_torch.tasks.registry import make_task
from eant_torch.tasks.servo import ibvs_network


def test_reoptimise_writes_curves_plot_and_a_better_network(tmp_path: Path, capsys) -> None:
    genome = tmp_path / "net.json"
    minimal(10, 3).save(genome)
    out = tmp_path / "reopt"
    assert main([str(genome), "--task", "servo3dof", "--seeds", "2", "--max-fevals", "600", "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    assert record["weights"] == 33 and len(record["curves"]) == 2
    for curve in record["curves"]:
        assert curve["fevals"] == sorted(curve["fevals"]) and curve["fevals"][-1] >= 600
        assert curve["best"] == sorted(curve["best"]) and curve["final"] > record["start_fitness"]
    assert (out / "fitness_vs_fevals.png").stat().st_size > 0
    assert Genome.load(out / "best.json").n_inputs == 10
    assert main([str(genome), "--task", "servo3dof", "--out", str(out)]) == 2  # never into a results directory
    assert "already holds files" in capsys.readouterr().err


def test_a_long_reoptimisation_reports_its_progress_off_a_terminal() -> None:
    stream = io.StringIO()  # a log file, not a terminal: plain lines, here one at every report (every=0)
    progress = Progress(seeds=2, max_fevals=300, stream=stream, every=0.0)
    curves, _ = reoptimise(minimal(10, 3), make_task("servo3dof"), seeds=2, max_fevals=300, sigma0=0.3,
                           subsample=None, progress=progress)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("seed 1/2: ") and lines[-1].startswith("seed 2/2: ")
    assert lines[-1].endswith(f"best {curves[1]['best'][-1]:.6g}") and "of 300 evaluations" in lines[-1]


def test_grow_to_reaches_the_size_and_keeps_the_fitness(tmp_path: Path) -> None:
    genome = tmp_path / "net.json"
    minimal(10, 3).with_weights(np.linspace(-0.2, 0.2, 33)).save(genome)
    out = tmp_path / "grown"
    assert main([str(genome), "--task", "servo3dof", "--seeds", "1", "--max-fevals", "100", "--grow-to", "60",
                 "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    start = Genome.load(out / "start.json")
    assert len(start) >= 60 and record["weights"] == len(start) and record["grown"] == {"to": 60, "seed": 0}
    task = make_task("servo3dof")
    # new weights are 0: the same fitness, up to the rounding of a differently shaped forward pass
    assert evaluate_genome(task, start) == pytest.approx(evaluate_genome(task, Genome.load(genome)), rel=1e-9)
    assert grow(Genome.load(genome), weights=60, rng=np.random.default_rng(0)) == start  # seeded


def test_task_options_and_train_cases_set_the_objective_and_the_sample(tmp_path: Path, capsys, monkeypatch) -> None:
    # the eager kernel: compiling the closed loop's steps for three task counts would cost a minute on a cold cache
    monkeypatch.setenv(servo_kernel.COMPILE_ENV, "0")
    genome = tmp_path / "net.json"
    minimal(10, 3).with_weights(np.linspace(-0.2, 0.2, 33)).save(genome)
    out = tmp_path / "closed"
    assert main([str(genome), "--task", "servo3dof", "--seeds", "1", "--max-fevals", "100", "--train-cases", "200",
                 "--task-option", "objective=closed_loop", "--task-option", "steps=3", "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    assert record["task_options"] == {"objective": "closed_loop", "steps": 3} and record["train_cases"] == 200
    closed = make_task("servo3dof", objective="closed_loop", steps=3)
    cases = np.sort(np.random.default_rng(0).choice(closed.n_tasks, size=200, replace=False))
    assert record["start_fitness"] == evaluate_genome(closed.subset(cases), Genome.load(genome))
    best = Genome.load(out / "best.json")
    assert record["best_train_fitness_all_cases"] == evaluate_genome(closed, best)
    assert record["best_test_fitness"] == evaluate_genome(make_task("servo3dof", split="test", objective="closed_loop",
                                                                    steps=3), best)
    for bad, message in ((["--task-option", "stepz=3"], "has no option 'stepz'"),
                         (["--train-cases", "0"], "--train-cases needs")):
        assert main([str(genome), "--task", "servo3dof", *bad, "--out", str(tmp_path / "bad")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_a_network_trained_on_hard_train_is_judged_on_the_hard_split(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv(servo_kernel.COMPILE_ENV, "0")
    genome = tmp_path / "net.json"
    minimal(16, 6).with_weights(np.linspace(-0.1, 0.1, 102)).save(genome)
    out = tmp_path / "hard"
    assert main([str(genome), "--task", "servo6dof", "--seeds", "1", "--max-fevals", "30", "--train-cases", "100",
                 "--task-option", "split=hard_train", "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    best = Genome.load(out / "best.json")
    assert record["best_test_fitness"] == evaluate_genome(make_task("servo6dof", split="hard"), best)


def test_an_ibvs_start_is_saved_and_starts_at_ibvs(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv(servo_kernel.COMPILE_ENV, "0")
    out = tmp_path / "ibvs"
    common = ["--task", "servo3dof", "--seeds", "1", "--max-fevals", "40", "--train-cases", "100",
              "--task-option", "observation=ibvs", "--task-option", "objective=closed_loop_success",
              "--task-option", "steps=3"]
    assert main(["--ibvs-gain", "0.7", *common, "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    task = make_task("servo3dof", observation="ibvs")
    start = Genome.load(out / "start.json")
    assert start == ibvs_network(task, 0.7) and record["genome"] == "ibvs_network(gain=0.7)"
    assert record["final"][0] >= record["start_fitness"]
    scheduled = tmp_path / "scheduled"
    assert main(["--ibvs-gain", "0.7", "--ibvs-schedule", "2", *common, "--out", str(scheduled)]) == 0
    assert Genome.load(scheduled / "start.json") == ibvs_network(task, 0.7, schedule=2.0)
    assert json.loads((scheduled / "curves.json").read_text())["genome"] == "ibvs_network(gain=0.7, schedule=2)"
    for bad, message in ((["--ibvs-gain", "0.7", str(out / "start.json")], "not both"), ([], "not both"),
                         (["--ibvs-schedule", "2", str(out / "start.json")], "need --ibvs-gain"),
                         (["--ibvs-gain", "0.7", "--task-option", "observation=paper"], "observation='ibvs'")):
        assert main([*bad, *common[:-6], "--out", str(tmp_path / "bad")]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
