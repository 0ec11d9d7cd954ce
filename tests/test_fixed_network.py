"""The fixed-network controls (cmaes_fixed5/10) and the new top-level keys through the real entry point."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from eant_torch.genome.linear import Genome
from runs import TINY, refusal, train_py

ROOT = Path(__file__).resolve().parent.parent


def train(run_dir: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    result = train_py(f"hydra.run.dir={run_dir}", "progress=false", *overrides)
    if check and result.returncode != 0:
        raise AssertionError(f"train.py failed ({result.returncode}):\n{result.stdout}\n{result.stderr}")
    return result


def records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.slow
def test_cmaes_fixed5_trains_the_fixed_network_on_servo3dof(tmp_path: Path) -> None:
    run_dir = tmp_path / "fixed5"
    train(run_dir, "+experiment=cmaes_fixed5", "generations=2", "population=2", "exploitation.max_generations=15",
          "export=false")
    assert json.loads((run_dir / "run.json").read_text())["experiment"] == "cmaes_fixed5"
    best = Genome.load(run_dir / "best.json")
    assert (len(best), best.n_hidden, best.n_jumpers) == (98, 5, 10)
    members = records(run_dir / "members.jsonl")
    assert {m["origin"] for m in members} == {"layered", "copy"}
    assert {m["weights"] for m in members} == {98}
    rows = records(run_dir / "history.jsonl")
    assert [r["generation"] for r in rows] == [0, 1, 2]
    assert rows[-1]["best_train"] > rows[0]["best_train"]  # re-optimising the copies pays
    assert rows[-1]["best_test"] is not None


@pytest.mark.slow
def test_cmaes_fixed10_runs_on_a_pole_task_with_a_recurrent_layer(tmp_path: Path) -> None:
    run_dir = tmp_path / "fixed10"
    train(run_dir, "+experiment=cmaes_fixed10", "task=double_pole_nv", "initial_structure.recurrent=true",
          "generations=1", "population=2", "exploitation.max_generations=5", "export=false")
    best = Genome.load(run_dir / "best.json")
    assert (best.n_hidden, best.n_outputs) == (10, 1)
    assert best.has_recurrence and len(best) == 1 + best.n_inputs + 10 * (1 + best.n_inputs + 10)


@pytest.mark.parametrize(("override", "message"), [
    ("selection=best", "selection must be one of paper, legacy"),
    ("clone_tolerance=-1", "clone_tolerance must be a number in [0, 1)"),
    ("pruning=2", "pruning must be a number in [0, 1) or None"),
    ("initial_structure.hidden=0", "initial_structure.hidden must be an integer in [1, 4,096]"),
])
def test_bad_new_keys_stop_with_one_line_before_any_file(tmp_path: Path, override: str, message: str, capsys) -> None:
    top_level = override.startswith(("selection", "clone", "pruning"))
    overrides = [*TINY, override] if top_level else [*TINY, "+experiment=cmaes_fixed5", override]
    err = refusal(tmp_path / "run", overrides, capsys)
    assert message in err and err.strip().count("\n") == 0, err
    assert not (tmp_path / "run" / "config.yaml").exists()
