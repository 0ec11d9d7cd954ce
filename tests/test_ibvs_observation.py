"""The IBVS command as network inputs (task.observation=ibvs) and its compiled solve (ibvs_kernel.py)."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.baselines import (
    ConstantGain, InteractionController, NetworkController, closed_loop, interaction_motion, tuning_subset,
)
from eant_torch.tasks.ibvs_kernel import mean_matrix_commands
from eant_torch.tasks.servo import ServoTask, ibvs_network

REAL3 = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.1}
REAL6 = {**REAL3, "turn_noise": 0.0005}


@pytest.mark.parametrize("dof, split", [(3, "test"), (6, "test"), (6, "hard")])
def test_the_compiled_solve_equals_lstsq_of_the_mean_matrix(dof: int, split: str) -> None:
    task = ServoTask(dof=dof, split=split, compiled=False, **(REAL3 if dof == 3 else REAL6))
    seen = task.sense(task.start_features)
    lstsq = interaction_motion(task, "mean_matrix", features=seen)
    torch.testing.assert_close(task.ibvs_command(seen), lstsq, rtol=1e-8, atol=1e-10)
    moved = torch.stack([seen, task.desired_features + 0.1 * (seen - task.desired_features)])  # [2, s, 8]
    assert task.ibvs_command(moved).shape == (2, task.n_tasks, dof)
    torch.testing.assert_close(task.ibvs_command(moved)[1], interaction_motion(task, "mean_matrix", features=moved[1]),
                               rtol=1e-8, atol=1e-10)


def test_a_singular_image_is_flagged_and_solved_by_lstsq() -> None:
    task = ServoTask(dof=6, split="test", compiled=False)
    seen = task.sense(task.start_features).clone()
    task.desired_features = task.desired_features.clone()
    task.desired_features[3] = task.desired_features[3, :2].repeat(4)  # four markers taught at one point,
    seen[3] = task.desired_features[3] + 0.01  # and seen at another: L and L* of rank 3
    _, singular = mean_matrix_commands(seen, task.desired_features, task.teach_points[..., 2],
                                       focal=task.focal_length, scale=task.output_scale)
    assert singular.tolist() == [i == 3 for i in range(task.n_tasks)]
    command = task.ibvs_command(seen)
    least_norm = torch.linalg.pinv(task.mean_matrix(seen)[3]) @ (task.desired_features - seen)[3]
    assert bool(torch.isfinite(command).all())
    torch.testing.assert_close(command[3], least_norm, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("structure", [{}, {"schedule": 2.0}, {"hidden": 4}])
@pytest.mark.parametrize("dof", [3, 6])
def test_the_ibvs_network_servos_as_ibvs_at_its_gain(dof: int, structure: dict[str, Any]) -> None:
    full = ServoTask(dof=dof, split="train", compiled=False, observation="ibvs", **(REAL3 if dof == 3 else REAL6))
    task = tuning_subset(full, 120, seed=0)
    genome = ibvs_network(task, 0.6, **structure)
    assert task.n_inputs == {3: 13, 6: 22}[dof] and genome.n_inputs == task.n_inputs
    assert genome.n_hidden == {"schedule": dof, "hidden": 4}.get(next(iter(structure), ""), 0)
    net = compile_genome(genome, dtype=torch.float64)
    network = closed_loop(task, NetworkController(net=net), steps=6)
    ibvs = closed_loop(task, InteractionController(task=task, mode="mean_matrix", gain=ConstantGain(0.6)), steps=6)
    assert network.success_at == ibvs.success_at and network.success_rate > 0.5
    assert network.median_final_rms == pytest.approx(ibvs.median_final_rms, rel=1e-6)


@pytest.mark.parametrize("dof", [3, 6])
def test_the_stepwise_loop_feeds_the_command_of_each_image(dof: int) -> None:
    conditions = REAL3 if dof == 3 else REAL6
    full = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop", steps=4, observation="ibvs",
                     **conditions)
    task = full.subset(torch.arange(0, full.n_tasks, 8))
    genome = ibvs_network(task, 0.5)
    net = compile_genome(genome, dtype=torch.float64)
    weights = torch.tensor(genome.weights, dtype=torch.float64) + 0.02 * torch.randn(
        2, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(dof))
    expected = torch.zeros(2, dtype=torch.float64)
    with torch.inference_mode():
        for p, w in enumerate(weights):
            points, features = task.marker_points, task.start_features
            for look in range(task.steps):
                y = net(task.observe(task.sense(features, look)), weights=w[None])
                points, features, bad = task.step(y, points, look)
                expected[p] -= task.task_errors(features, bad).mean().sqrt() / task.steps
        torch.testing.assert_close(task.closed_loop_fitness(net, weights), expected, rtol=1e-9, atol=0.0)


def test_the_observation_is_checked() -> None:
    with pytest.raises(ValueError, match="task.observation must be one of"):
        ServoTask(dof=3, compiled=False, observation="depth")
    with pytest.raises(ValueError, match="stepwise loop only"):
        ServoTask(dof=3, compiled=False, objective="closed_loop", observation="ibvs", loop="fused")
    with pytest.raises(ValueError, match="observation='ibvs'"):
        ibvs_network(ServoTask(dof=3, compiled=False), 0.5)
    with pytest.raises(ValueError, match="not both"):
        ibvs_network(ServoTask(dof=3, compiled=False, observation="ibvs"), 0.5, schedule=1.0, hidden=4)
