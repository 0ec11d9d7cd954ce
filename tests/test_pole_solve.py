"""Solve-and-count on pole balancing: the real entry point, the CMA-ES stop, the cheap solve checks."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from runs import train_py

from eant_torch.exploitation.cmaes import CMAES
from eant_torch.search.exploration import Member
from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import pole
from eant_torch.tasks.pole import PoleTask

# Discrete-time LQR gains (force = -K @ state) of tests/test_pole.py: a known good double-pole controller.
LQR_K = np.array([2.50334105, 6.34889207, 139.43816057, 36.05306963, -83.68345009, -7.02556941])


@pytest.mark.slow
def test_train_stops_at_the_first_solved_champion(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    result = train_py(f"hydra.run.dir={run_dir}", "+experiment=pole", "task=double_pole", "task.max_steps=2000",
                      "+task.solve_steps=2000", "generations=5", "population=4", "exploitation.max_generations=60",
                      "progress=false", "export=false")
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    last = rows[-1]
    assert last["solved_by"] is not None
    assert last["generation"] < 5, "the run should stop at the first solve, not at the generation cap"
    assert all(r["solved_by"] is None for r in rows[:-1])
    match = re.search(r"solved by\s+member (\d+) at fitness evaluation ([\d,]+)", result.stderr)
    assert match, result.stderr
    assert int(match.group(1)) == last["solved_by"]
    assert 0 < int(match.group(2).replace(",", "")) == last["fevals_at_solve"] <= last["fevals"]
    state = json.loads((run_dir / "checkpoint.json").read_text())["state"]
    solver = next(Member.from_dict(m) for m in state["population"] if m["id"] == last["solved_by"])
    assert solver.stats["stop"] == "solved"
    task = PoleTask(variant="double_pole", max_steps=2000, solve_steps=2000)
    net = compile_genome(solver.genome)
    weights = torch.tensor(solver.genome.weights, dtype=torch.float32)
    assert int(task.balanced_steps(net, weights[None], max_steps=2000)[0]) == 2000
    assert task.is_solved(net, weights)


def test_cmaes_stops_all_runs_when_one_solves_and_checks_only_real_candidates(monkeypatch) -> None:
    task = PoleTask(variant="single_pole", max_steps=1000, solve_steps=1000)
    assert task.solve_threshold == 1000.0
    checked: list[float] = []
    is_solved = task.is_solved

    def counting(net, weights):
        w = torch.as_tensor(weights, dtype=torch.float32)[None]
        checked.append(float(task.balanced_steps(net, w, max_steps=1000)[0]))
        return is_solved(net, weights)

    monkeypatch.setattr(task, "is_solved", counting)
    genome = minimal(task.n_inputs, task.n_outputs)
    cmaes = CMAES(sigma0=1.0, window=50, tol_improvement=1e-3, tol_std=1e-4, max_generations=80, runs=3)
    results = cmaes.run_batch(genome, task, np.random.SeedSequence(3).spawn(3))
    stops = sorted(r.stats["stop"] for r in results)
    assert stops.count("solved") >= 1, stops
    assert set(stops) <= {"solved", "solved_by_other_run"}, stops
    assert len({r.stats["generations"] for r in results}) == 1  # they stopped together
    assert checked and all(steps >= 1000 for steps in checked)  # no check below the threshold
    solver = next(r for r in results if r.stats["stop"] == "solved")
    assert solver.fitness == 1000.0
    assert 1 < solver.stats["fevals_at_solve"] <= sum(r.fevals for r in results)
    net = compile_genome(solver.genome)
    assert task.is_solved(net, torch.tensor(solver.genome.weights, dtype=torch.float32))


def _count_runs(monkeypatch, task: PoleTask) -> list[tuple[int, int]]:
    calls: list[tuple[int, int]] = []
    run = task._run

    def counting(net, weights, starts, max_steps, **kwargs):
        calls.append((len(starts), max_steps))
        return run(net, weights, starts, max_steps, **kwargs)

    monkeypatch.setattr(task, "_run", counting)
    return calls


def test_markov_solve_check_reuses_the_fitness_episode(monkeypatch) -> None:
    task = PoleTask(variant="double_pole", max_steps=3000, solve_steps=3000)
    genome = minimal(task.n_inputs, task.n_outputs)
    net = compile_genome(genome)
    gains = -LQR_K / 5.0 * np.array(task.variant.scales)  # y = -K s / 5 on the scaled inputs
    good = torch.tensor([[1.0, *gains]], dtype=torch.float32)  # output weight, then the 6 input weights
    weights = torch.cat([torch.zeros_like(good), good])
    calls = _count_runs(monkeypatch, task)
    fitness = task.evaluate(net, weights)
    assert fitness.tolist()[1] == 3000.0 and fitness[0] < task.solve_threshold
    assert task.is_solved(net, weights[1])
    assert len(calls) == 1, "a row the fitness episode balanced to max_steps >= solve_steps is not re-run"
    other = task.evaluate(net, weights[:1])  # a newer evaluate forgets the older rows
    assert other[0] < task.solve_threshold
    assert task.is_solved(net, weights[1]) and calls[-1] == (1, 3000)


def test_dpnv_threshold_and_cheapest_check_first(monkeypatch) -> None:
    task = PoleTask(variant="double_pole_nv")
    assert task.solve_threshold == 0.1
    balanced = pole.gruau_fitness(np.array([1000]), np.array([1e6]))[0]  # full episode, a huge jiggle
    assert balanced > task.solve_threshold > pole.gruau_fitness(np.array([999]), np.array([1e6]))[0]
    genome = minimal(task.n_inputs, task.n_outputs)
    net = compile_genome(genome)
    calls = _count_runs(monkeypatch, task)
    assert not task.is_solved(net, torch.full((len(genome),), 0.5))
    assert calls == [(1, 1000)], "a candidate that falls within 1000 steps must skip the costly checks"



class CappedTask:
    """Fitness ``min(w0, 1)`` (capped at the solve threshold); solved only once ``w0 > 2``."""

    n_inputs, n_outputs, solve_threshold = 1, 1, 1.0

    def __init__(self) -> None:
        self.checks = 0

    def evaluate(self, net, weights: torch.Tensor) -> torch.Tensor:
        return weights[:, 1].to(torch.float64).clamp(max=1.0)

    def is_solved(self, net, weights) -> bool:
        self.checks += 1
        return float(torch.as_tensor(weights)[1]) > 2.0


def test_a_capped_fitness_does_not_block_the_solve_check() -> None:
    task = CappedTask()
    genome = minimal(1, 1, weight=0.0)  # weights: [output, input]; the input weight is trainable
    results = CMAES(sigma0=0.5, window=1000, tol_improvement=0.0, max_generations=300, runs=1).run_batch(
        genome, task, [np.random.SeedSequence(0)])
    assert results[0].stats["stop"] == "solved", results[0].stats
    assert task.checks > 1, "the best fitness stopped improving at the cap, yet later generations are checked"
    assert results[0].genome.weights[1] > 2.0  # the solving candidate is the result, not the first capped one
