"""The real entry point evolves a CartPole-v1 controller that passes Gymnasium's 475 over 100 fresh episodes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from runs import train_py

from eant_torch.search.exploration import Member
from eant_torch.genome.compiler import compile_genome

gym_task = pytest.importorskip("eant_torch.tasks.gym")
pytest.importorskip("gymnasium")



@pytest.mark.slow
def test_train_solves_cartpole(tmp_path: Path) -> None:
    run_dir = tmp_path / "cartpole"
    result = train_py(f"hydra.run.dir={run_dir}", "+experiment=gym", "task=gym", "task.env_id=CartPole-v1",
                      "generations=4", "seed=0", "progress=false", "export=false")
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    solved_by = rows[-1]["solved_by"]
    assert solved_by is not None, rows
    assert "solved by" in result.stderr
    state = json.loads((run_dir / "checkpoint.json").read_text())["state"]
    solver = next(Member.from_dict(m) for m in state["population"] if m["id"] == solved_by)
    task = gym_task.GymTask(env_id="CartPole-v1")
    net = compile_genome(solver.genome)
    weights = torch.tensor(solver.genome.weights, dtype=torch.float32)
    assert task.mean_return(net, weights, episodes=100) >= 475.0  # the default fresh-episode stream
    task.close()
