"""Image Jacobian baselines, closed-loop look-and-move and the baselines CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from eant_torch.tasks.baselines import (
    COARSE_DEPTH,
    DEPTH_MODES,
    ImageJacobianController,
    InteractionController,
    interaction_motion,
    NetworkController,
    baseline_levels,
    baselines,
    closed_loop,
    closed_loop_report,
    damped_alpha,
    image_jacobian_motion,
)
from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import camera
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


def _hand_matrix(image: list[float], depths: list[float], f: float) -> torch.Tensor:
    """The 3 DOF translation interaction matrix written out point by point (mm on the sensor)."""
    rows = []
    for j, z in enumerate(depths):
        x, y = image[2 * j] / f, image[2 * j + 1] / f
        rows += [[-f / z, 0.0, f * x / z], [0.0, -f / z, f * y / z]]
    return torch.tensor(rows, dtype=torch.float64)


def test_desired_depth_and_mean_matrix_baselines_against_a_hand_computation() -> None:
    task = ServoTask(dof=3, split="test", compiled=False, feature_noise=1.0, focal_error=0.05)
    measured = task.sense(task.start_features)
    f = task.focal_length  # nominal: the controllers do not know the true focal length
    for i in (0, 17, 512, 1022):
        desired, current = task.desired_features[i].tolist(), measured[i].tolist()
        taught = task.teach_points[i, :, 2].tolist()
        error = task.desired_features[i] - measured[i]
        scale = task.output_scale
        l_star = _hand_matrix(desired, taught, f)
        expected = {
            "desired_depth": torch.linalg.pinv(l_star) @ error / scale,
            "mean_matrix": torch.linalg.pinv(0.5 * (_hand_matrix(current, taught, f) + l_star)) @ error / scale,
            "coarse_depth": torch.linalg.pinv(_hand_matrix(current, [COARSE_DEPTH] * 4, f)) @ error / scale,
            "exact_depth": torch.linalg.pinv(_hand_matrix(current, task.marker_points[i, :, 2].tolist(), f))
            @ error / scale,
        }
        for mode, want in expected.items():
            torch.testing.assert_close(interaction_motion(task, mode)[i], want, rtol=1e-8, atol=1e-10)
    # Ideal conditions: the exact-depth matrix is the paper's Image Jacobian.
    ideal = ServoTask(dof=6, split="test", compiled=False)
    torch.testing.assert_close(interaction_motion(ideal, "exact_depth"), image_jacobian_motion(ideal),
                               rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(
        camera.interaction_matrix(ideal.start_features, ideal.marker_points[..., 2], 6),
        camera.image_jacobian(ideal.marker_points, 6), rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="mode"):
        interaction_motion(ideal, "true_depth")


def test_desired_depth_jacobian_levels_on_the_3dof_test_split() -> None:
    """The issue's hand computation: one-step fitness about -0.22; converges on every test task in 2.27 steps."""
    task = ServoTask(dof=3, split="test", compiled=False)
    assert float(task.fitness_of_motion(interaction_motion(task, "desired_depth"))) == pytest.approx(-0.22, abs=0.01)
    result = closed_loop(task, InteractionController(task=task, mode="desired_depth"), steps=10)
    assert result.success_rate == 1.0 and result.mean_steps == pytest.approx(2.27, abs=0.01)


def _cli(*args: str) -> list[dict]:
    completed = subprocess.run(
        [sys.executable, "-m", "eant_torch.cli.baselines", *args, "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=True,
    )
    return [json.loads(line) for line in completed.stdout.splitlines()]


@pytest.mark.slow  # the CLI in its own process over every controller
def test_cli_prints_sane_json() -> None:
    rows = _cli("--task", "servo3dof", "--split", "test")
    names = ["no_move"] + [name + suffix for name in DEPTH_MODES for suffix in ("", "_damped")]
    assert [row["controller"] for row in rows] == names
    by_name = {row["controller"]: row for row in rows}
    assert by_name["no_move"]["one_step"] == pytest.approx(-0.85, abs=0.01)
    levels = baselines("servo3dof", split="test")
    assert by_name["exact_depth"]["one_step"] == pytest.approx(levels["image_jacobian"], abs=1e-9)
    assert by_name["exact_depth_damped"]["alpha"] == pytest.approx(levels["alpha"], abs=1e-6)
    assert all(row["split"] == "test" and row["conditions"] == "ideal" for row in rows)
    lines = _cli("--task", "servo3dof", "--closed-loop", "3", "--conditions", "real")
    assert len(lines) == 9 and lines[3]["controller"] == "desired_depth" and lines[3]["steps"] == 3
    assert all(0.0 <= line["success_rate"] <= 1.0 and line["conditions"] == "real" for line in lines)
    assert lines[3]["success_rate"] > 0.9
