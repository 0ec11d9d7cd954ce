"""Image Jacobian baselines, closed-loop look-and-move and the baselines CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from eant_torch.baselines import (
    ImageJacobianController,
    NetworkController,
    baseline_levels,
    baselines,
    closed_loop,
    closed_loop_report,
    damped_alpha,
    image_jacobian_motion,
)
from eant_torch.genome import minimal
from eant_torch.network import compile_genome
from eant_torch.tasks.servo import ServoTask

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def task3() -> ServoTask:
    return ServoTask(dof=3, split="train")


@pytest.fixture(scope="module")
def task6_test() -> ServoTask:
    return ServoTask(dof=6, split="test")


def test_image_jacobian_motion_is_the_pseudoinverse_step(task3: ServoTask, task6_test: ServoTask) -> None:
    for task in (task3, task6_test):
        jacobian = task.image_jacobian()
        expected = (torch.linalg.pinv(jacobian) @ (task.desired_features - task.start_features)[..., None])[..., 0]
        torch.testing.assert_close(image_jacobian_motion(task), expected, rtol=1e-8, atol=1e-9)


def test_image_jacobian_levels_match_the_paper_on_3dof() -> None:
    """Paper section 5.5: no move -0.85, undamped Image Jacobian -0.61 (we accept +-0.05)."""
    for split in ("train", "test"):
        result = baselines("servo3dof", split=split)
        assert abs(result["no_move"] + 0.85) < 0.01
        assert abs(result["image_jacobian"] + 0.61) < 0.05, result
        assert result["image_jacobian_damped"] > result["image_jacobian"]
        assert 0.0 < result["alpha"] <= 1.5


def test_damped_alpha_is_the_best_constant(task3: ServoTask) -> None:
    motion = image_jacobian_motion(task3)
    alpha = damped_alpha(task3, motion)
    best = float(task3.fitness_of_motion(alpha * motion))
    for other in (0.3, 0.6, alpha - 0.02, alpha + 0.02, 1.0, 1.5):
        assert best >= float(task3.fitness_of_motion(other * motion)) - 1e-9
    assert set(baseline_levels("servo3dof")) == {"no_move", "image_jacobian", "image_jacobian_damped"}


def test_closed_loop_image_jacobian_converges(task3: ServoTask) -> None:
    alpha = baselines("servo3dof")["alpha"]
    damped = closed_loop(task3, ImageJacobianController(task=task3, alpha=alpha), steps=8)
    undamped = closed_loop(task3, ImageJacobianController(task=task3), steps=8)
    assert damped.success_rate > 0.95 and damped.final_rms < 0.1
    assert 1.0 <= damped.mean_steps <= 8.0
    assert undamped.bad_rate > damped.bad_rate  # the undamped step overshoots into badness more often
    assert len(damped.fitness) == 9 and damped.fitness[0] == pytest.approx(-0.85)
    assert damped.fitness[-1] > damped.fitness[1] > damped.fitness[0]


def test_closed_loop_with_an_exact_controller_succeeds_in_one_step(task3: ServoTask) -> None:
    class Exact:
        uses_pose = True

        def __call__(self, inputs: torch.Tensor, *, points: torch.Tensor) -> torch.Tensor:
            return (points[:, 0] - task3.teach_points[:, 0]) / task3.output_scale

    result = closed_loop(task3, Exact(), steps=3)
    assert result.success_rate == 1.0 and result.mean_steps == 1.0 and result.bad_rate == 0.0
    assert result.final_rms < 1e-9


def test_closed_loop_of_the_zero_network_never_moves(task6_test: ServoTask) -> None:
    genome = minimal(16, 6)
    net = compile_genome(genome)
    controller = NetworkController(net=net, weights=torch.tensor(genome.weights, dtype=torch.float32))
    result = closed_loop(task6_test, controller, steps=2)
    assert result.success_rate == 0.0 and result.bad_rate == 0.0 and result.mean_steps is None
    assert result.fitness == pytest.approx([task6_test.no_move_fitness()] * 3)
    report = closed_loop_report(task6_test, net, torch.tensor(genome.weights, dtype=torch.float32), steps=2)
    assert report["success_rate"] == 0.0 and json.loads(json.dumps(report, allow_nan=False)) == report
    with pytest.raises(ValueError, match="steps"):
        closed_loop(task6_test, controller, steps=0)


def _cli(*args: str) -> list[dict]:
    completed = subprocess.run(
        [sys.executable, "-m", "eant_torch.baselines", *args, "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=True,
    )
    return [json.loads(line) for line in completed.stdout.splitlines()]


def test_cli_prints_sane_json() -> None:
    [result] = _cli("--task", "servo3dof", "--split", "test")
    assert set(result) == {"task", "split", "no_move", "image_jacobian", "image_jacobian_damped", "alpha"}
    assert (result["task"], result["split"]) == ("servo3dof", "test")
    assert result["no_move"] == pytest.approx(-0.85, abs=0.01)
    assert -0.7 < result["image_jacobian"] < result["image_jacobian_damped"] < 0.0
    lines = _cli("--task", "servo3dof", "--closed-loop", "3")
    assert len(lines) == 3 and lines[1]["controller"] == "image_jacobian" and lines[2]["steps"] == 3
    assert 0.0 <= lines[2]["success_rate"] <= 1.0
