"""Servo task subsets (issue #15): eq. (1) over a subsample of the moves, each task keeping its own draws."""

from __future__ import annotations

import pickle

import pytest
import torch

from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.servo import PER_MOVE, ServoTask
from eant_torch.tasks.servo_kernel import MoveErrors

REAL = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.2, "turn_noise": 0.002}


def _net_and_weights(task: ServoTask, dtype: torch.dtype = torch.float32):
    genome = minimal(task.n_inputs, task.dof, activation="tanh")
    weights = 0.3 * torch.randn(3, len(genome), generator=torch.Generator().manual_seed(task.dof), dtype=dtype)
    return compile_genome(genome, dtype=dtype), weights


def _indices(task: ServoTask, size: int, seed: int = 1) -> torch.Tensor:
    return torch.randperm(task.n_tasks, generator=torch.Generator().manual_seed(seed))[:size]


@pytest.mark.parametrize("dof,conditions,objective", [(3, {}, "one_step"), (6, REAL, "one_step"),
                                                      (3, REAL, "closed_loop"), (6, {}, "closed_loop")])
def test_the_subset_of_every_task_in_order_is_bit_for_bit_the_full_task(dof: int, conditions: dict,
                                                                        objective: str) -> None:
    task = ServoTask(dof=dof, split="test", compiled=False, objective=objective, steps=3, **conditions)
    net, weights = _net_and_weights(task)
    whole = task.subset(range(task.n_tasks))
    assert whole.n_tasks == task.n_tasks and torch.equal(whole.inputs, task.inputs)
    assert torch.equal(whole.evaluate(net, weights), task.evaluate(net, weights))


def _explicit(task: ServoTask, net, weights: torch.Tensor, rows: torch.Tensor, steps: int) -> torch.Tensor:
    """Eq. (1) over tasks ``rows`` only, from the full task's per-task errors of explicit look-and-move steps."""
    total = torch.zeros(len(weights), dtype=torch.float64)
    points, features, state = task.marker_points, task.start_features, None
    for look in range(steps):
        u, state = net.step(task.observe(task.sense(features, look)), state, weights)
        points, features, bad = task.step(u, points, look)
        total += -task.task_errors(features, bad)[:, rows].mean(dim=-1).sqrt()
    return total / steps


@pytest.mark.parametrize("dof,conditions", [(3, {}), (3, REAL), (6, REAL)])
@pytest.mark.parametrize("objective", ["one_step", "closed_loop"])
def test_a_subsets_fitness_is_eq1_over_its_tasks_only(dof: int, conditions: dict, objective: str) -> None:
    steps = 3 if objective == "closed_loop" else 1
    task = ServoTask(dof=dof, split="test", compiled=False, objective=objective, steps=steps, **conditions)
    net, weights = _net_and_weights(task, torch.float64)
    rows = _indices(task, 100)
    sub = task.subset(rows)
    expected = _explicit(task, net, weights, rows, steps)
    torch.testing.assert_close(sub.evaluate(net, weights), expected, rtol=1e-10, atol=1e-12)
    assert not torch.allclose(sub.evaluate(net, weights), task.evaluate(net, weights), rtol=1e-3)  # not the full set
    for name in PER_MOVE:  # gathered when read, as the full task's rows
        full = getattr(task, name)
        assert full is None and getattr(sub, name) is None or torch.equal(getattr(sub, name), full[rows]), name
    if conditions:  # the per-task draws follow their tasks
        torch.testing.assert_close(sub.true_focal_length, task.true_focal_length[rows], rtol=0, atol=0)
        assert torch.equal(sub.disturbances.gain, task.disturbances.gain[rows])
        for look in range(3):
            assert torch.equal(sub.disturbances.feature_noise(look), task.disturbances.feature_noise(look)[rows])
            assert torch.equal(sub.disturbances.move_noise(look), task.disturbances.move_noise(look)[rows])


@pytest.mark.parametrize("dof,conditions", [(3, {}), (6, REAL)])
def test_the_kernel_columns_of_a_subset_are_those_of_its_tasks(dof: int, conditions: dict) -> None:
    task = ServoTask(dof=dof, split="test", compiled=False, **conditions)
    rows = _indices(task, 100)
    focal = None if task.true_focal_length is None else task.true_focal_length[rows]
    built = MoveErrors(points=task.marker_points[rows], desired=task.desired_features[rows], focal=focal)
    gathered = MoveErrors(points=task.marker_points, desired=task.desired_features,
                          focal=task.true_focal_length).subset(rows)
    for name in ("rows", "target", "focal"):
        assert (getattr(built, name) is None and getattr(gathered, name) is None
                or torch.equal(getattr(gathered, name), getattr(built, name))), name
    assert gathered.shared_depth == built.shared_depth


def test_subsets_compose_pickle_small_and_share_the_draws() -> None:
    task = ServoTask(dof=3, split="test", compiled=False, objective="closed_loop", steps=2, **REAL)
    net, weights = _net_and_weights(task)
    first = _indices(task, 200)
    second = torch.arange(0, 200, 3)
    nested, direct = task.subset(first).subset(second), task.subset(first[second])
    assert torch.equal(nested.evaluate(net, weights), direct.evaluate(net, weights))
    payload = pickle.dumps(nested)
    assert len(payload) < 2_000  # the full task's arguments and the indices, not the scene
    again = pickle.loads(payload)
    assert again.n_tasks == len(second) and torch.equal(again.evaluate(net, weights), direct.evaluate(net, weights))
    assert "subset of 1023" in repr(nested)


def test_bad_indices_name_the_key() -> None:
    task = ServoTask(dof=3, split="test", compiled=False)
    for bad in ([], [[0, 1]], [0.5], [True, False], [0, task.n_tasks], [-1]):
        with pytest.raises(ValueError, match="indices"):
            task.subset(bad)


@pytest.mark.compiled
def test_a_new_subset_of_the_same_size_reuses_the_compiled_kernel() -> None:
    task, eager = ServoTask(dof=3, split="test"), ServoTask(dof=3, split="test", compiled=False)
    net, weights = _net_and_weights(task)
    task.subset(_indices(task, 64, seed=0)).evaluate(net, weights)  # compiles the graph for 64 tasks
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    for seed in (1, 2):
        rows = _indices(task, 64, seed=seed)
        torch.testing.assert_close(task.subset(rows).evaluate(net, weights), eager.subset(rows).evaluate(net, weights),
                                   rtol=1e-6, atol=1e-9)
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs
