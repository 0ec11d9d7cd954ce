"""The command-line tools: evaluate a saved network, report runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from eant_torch.tasks.baselines import baseline_levels
from eant_torch.cli.evaluate import evaluate
from eant_torch.genome.linear import minimal
from runs import run_cli as cli

ROOT = Path(__file__).resolve().parent.parent


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_evaluate_the_zero_network_is_the_no_move_level(tmp_path: Path) -> None:
    path = tmp_path / "zero.json"
    minimal(10, 3).save(path)
    result = run("-m", "eant_torch.cli.evaluate", str(path), "--task", "servo3dof", "--split", "test", "--json",
                 "--closed-loop", "3")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["fitness"] == pytest.approx(baseline_levels("servo3dof", split="test")["no_move"], abs=1e-6)
    assert report["split"] == "test" and report["weights"] == 33
    assert report["closed_loop"]["success_rate"] == 0.0  # it never moves


def test_evaluate_refuses_bad_input_with_one_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": "eant-genome/1", "n_inputs": 2, "n_outputs": 1, "genes": [')
    result = cli("evaluate", str(broken), "--task", "servo3dof")
    assert result.returncode == 2 and "not valid JSON" in result.stderr
    assert result.stderr.strip().count("\n") == 0
    wrong = tmp_path / "wrong.json"
    minimal(3, 1).save(wrong)
    with pytest.raises(ValueError, match="needs 10 and 3"):
        evaluate(minimal(3, 1), "servo3dof")
    result = cli("evaluate", str(wrong), "--task", "servo3dof")
    assert result.returncode == 2 and "needs 10 and 3" in result.stderr


@pytest.mark.slow
def test_report_of_a_run_writes_figures_and_table(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    result = run("train.py", f"hydra.run.dir={run_dir}", "+experiment=cmaes_few", "generations=1", "population=2",
                 "exploitation.max_generations=10", "export=false")
    assert result.returncode == 0, result.stderr
    result = run("-m", "eant_torch.cli.report", str(tmp_path))
    assert result.returncode == 0, result.stderr
    text = (tmp_path / "results.md").read_text()
    assert "| cmaes_few | 1 |" in text
    assert "Reference levels (training set): no_move -0.8500, image_jacobian -0.6137" in text
    assert (tmp_path / "fitness.png").stat().st_size > 10_000
    assert (tmp_path / "train_vs_test.png").stat().st_size > 10_000
    assert cli("report", str(tmp_path / "nothing")).returncode == 2


def test_closed_loop_of_a_pole_genome_is_refused_before_any_work(tmp_path: Path) -> None:
    path = tmp_path / "pole.json"
    minimal(3, 1).save(path)
    result = cli("evaluate", str(path), "--task", "double_pole_nv", "--closed-loop", "3")
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""  # no fitness printed: refused before the evaluation
    assert result.stderr.strip() == ("error: --closed-loop runs look-and-move steps of the visual-servoing tasks; "
                                     "task 'double_pole_nv' is a PoleTask")


@pytest.mark.parametrize(("content", "words"), [
    ('{"generation": 0, "best_train": -0.5\n', "history.jsonl:1: not valid JSON"),
    ('[1, 2]\n', "history.jsonl:1: not a JSON object"),
    ('{"generation": 0}\n', "history.jsonl:1: lacks best_train"),
])
def test_report_on_a_corrupt_history_names_the_file(tmp_path: Path, content: str, words: str) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "history.jsonl").write_text(content)
    result = cli("report", str(tmp_path))
    assert result.returncode == 2
    assert result.stderr.strip().startswith(f"error: {run_dir / 'history.jsonl'}"), result.stderr
    assert words in result.stderr and result.stderr.strip().count("\n") == 0, result.stderr
