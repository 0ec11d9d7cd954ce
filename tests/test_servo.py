"""Visual-servoing task: geometry, fitness, badness, data-set generation and the fast paths."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import camera, servo
from eant_torch.tasks.servo import ServoTask, build_scene, make_servo_splits, make_servo_task


@pytest.fixture(scope="module")
def task3() -> ServoTask:
    return ServoTask(dof=3, split="train", seed=0)


@pytest.fixture(scope="module")
def task3_test() -> ServoTask:
    return ServoTask(dof=3, split="test", seed=0)


@pytest.fixture(scope="module")
def task6() -> ServoTask:
    return ServoTask(dof=6, split="train", seed=0)


@pytest.fixture(scope="module")
def task6_test() -> ServoTask:
    return ServoTask(dof=6, split="test", seed=0)


def _numpy_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R_y(yaw) R_x(pitch) R_z(roll), written out independently of camera.rotation_matrix."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return ry @ rx @ rz


# ------------------------------------------------------------------ geometry
def test_projection_and_move_match_an_independent_pinhole_computation() -> None:
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-60, 60, 40), rng.uniform(-40, 40, 40), rng.uniform(200, 900, 40)])
    pose = np.array([12.0, -7.0, 30.0, 0.1, -0.05, 0.3])
    rotation = _numpy_rotation(*pose[3:])
    # New camera at pose[:3] with axes rotation[:, i] (old frame): p' = R^T (p - t).
    expected_points = (rotation.T @ (points - pose[:3]).T).T
    expected = np.column_stack([4.0 * expected_points[:, 0] / expected_points[:, 2],
                                4.0 * expected_points[:, 1] / expected_points[:, 2]])
    moved = camera.move_points(torch.tensor(points).reshape(10, 4, 3), torch.tensor(pose).expand(10, 6))
    features = camera.project(moved, 4.0)
    np.testing.assert_allclose(moved.reshape(40, 3).numpy(), expected_points, rtol=1e-12, atol=1e-9)
    inside = (np.abs(expected[:, 0]) <= camera.FEATURE_LIMIT_X) & (np.abs(expected[:, 1]) <= camera.FEATURE_LIMIT_Y)
    np.testing.assert_allclose(features.reshape(40, 2).numpy()[inside], expected[inside], rtol=1e-12)
    assert camera.FOCAL_LENGTH == servo.ServoTask(dof=3).focal_length


def test_rotation_matrix_is_orthonormal_and_euler_angles_invert_it() -> None:
    angles = torch.tensor([[0.3, -0.2, 1.1], [-2.0, 1.2, -3.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    rotation = camera.rotation_matrix(*angles.unbind(-1))
    np.testing.assert_allclose(rotation.numpy()[0], _numpy_rotation(0.3, -0.2, 1.1), atol=1e-15)
    eye = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    torch.testing.assert_close(rotation @ rotation.mT, eye)
    torch.testing.assert_close(torch.linalg.det(rotation), torch.ones(3, dtype=torch.float64))
    torch.testing.assert_close(camera.euler_angles(rotation), angles)


def test_marker_layout_is_asymmetric(task3: ServoTask) -> None:
    image = task3.desired_features.unflatten(-1, (4, 2))
    diagonals = torch.linalg.vector_norm(image[:, :2] - image[:, 2:], dim=-1)
    assert float((diagonals[:, 0] / diagonals[:, 1]).min()) > 1.05


@pytest.mark.parametrize("dof", [3, 6])
def test_image_jacobian_matches_finite_differences(dof: int, task3: ServoTask, task6_test: ServoTask) -> None:
    task = task3 if dof == 3 else task6_test
    h = 1e-5
    steps = h * torch.eye(dof, dtype=torch.float64)[:, None, :].expand(dof, task.n_tasks, dof)
    plus, _ = task.move(steps)
    minus, _ = task.move(-steps)
    numeric = ((plus - minus) / (2 * h)).permute(1, 2, 0)  # [s, 8, dof]
    torch.testing.assert_close(task.image_jacobian(), numeric, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("dof", [3, 6])
def test_exact_motion_drives_error_and_fitness_to_zero(dof: int, task3: ServoTask, task6_test: ServoTask) -> None:
    task = task3 if dof == 3 else task6_test
    u = task.exact_motion()
    features, bad = task.move(u)
    torch.testing.assert_close(features, task.desired_features, rtol=0, atol=1e-9)
    assert float(bad.abs().max()) == 0.0
    assert abs(float(task.fitness_of_motion(u))) < 1e-6
    assert task.no_move_fitness() < -0.5


# ------------------------------------------------------------------- badness
def _pose(z: float = 500.0, dx: float = 0.0) -> torch.Tensor:
    square = torch.tensor([[-20.0, -20.0], [20.0, -20.0], [20.0, 20.0], [-20.0, 20.0]], dtype=torch.float64)
    return torch.cat([square + torch.tensor([dx, 0.0], dtype=torch.float64), torch.full((4, 1), z)], dim=-1)


def _badness(points: torch.Tensor) -> float:
    return float(camera.badness(points, camera.project(points)))


def test_badness_is_zero_for_a_safe_visible_pose() -> None:
    assert _badness(_pose()) == 0.0


def test_badness_off_sensor_is_positive_and_graded() -> None:
    # At z=500 a marker leaves the sensor once f * x / z > 4/3 mm, i.e. x > 166.7 mm (dx > 146.7 mm).
    levels = [_badness(_pose(dx=dx)) for dx in (100.0, 140.0, 170.0, 250.0)]
    assert levels[0] == 0.0 and levels[1] == 0.0
    assert 0.0 < levels[2] < levels[3]


def test_badness_behind_camera_is_positive_and_graded() -> None:
    levels = [_badness(_pose(z=z)) for z in (-10.0, -100.0, -1000.0)]
    assert 0.0 < levels[0] < levels[1] < levels[2]


def test_badness_too_close_is_positive_and_graded() -> None:
    # A 2 mm pattern stays on the sensor however close the camera gets: only the distance rule fires.
    tiny = _pose(z=45.0) * torch.tensor([0.05, 0.05, 1.0], dtype=torch.float64)
    closer = _pose(z=20.0) * torch.tensor([0.05, 0.05, 1.0], dtype=torch.float64)
    safe = _pose(z=60.0) * torch.tensor([0.05, 0.05, 1.0], dtype=torch.float64)
    assert _badness(safe) == 0.0
    assert 0.0 < _badness(tiny) < _badness(closer)


def test_move_reports_each_badness_case(task3: ServoTask) -> None:
    depth = task3.marker_points[:, 0, 2]
    cases = {
        "none": torch.zeros(task3.n_tasks, 3, dtype=torch.float64),
        "off": torch.stack([depth * 0.6, torch.zeros_like(depth), torch.zeros_like(depth)], -1),
        "behind": torch.stack([torch.zeros_like(depth), torch.zeros_like(depth), depth + 100.0], -1),
        "close": torch.stack([torch.zeros_like(depth), torch.zeros_like(depth), depth - 30.0], -1),
    }
    bad = {name: task3.move(u / task3.output_scale)[1] for name, u in cases.items()}
    assert float(bad["none"].abs().max()) == 0.0
    for name in ("off", "behind", "close"):
        assert bool((bad[name] > 0).all()), name


# --------------------------------------------------------- wild outputs, NaN
@pytest.mark.parametrize("value", [1e30, -1e30, math.inf, -math.inf, math.nan, 1e300])
def test_fitness_is_finite_for_wild_outputs(value: float, task3: ServoTask, task6_test: ServoTask) -> None:
    for task in (task3, task6_test):
        u = torch.full((2, task.n_tasks, task.dof), value, dtype=torch.float64)
        u[1, ::2] = 0.0  # half of the tasks sane
        fitness = task.fitness_of_motion(u)
        features, bad = task.move(u)
        assert bool(torch.isfinite(fitness).all()) and bool(torch.isfinite(features).all())
        assert bool(torch.isfinite(bad).all())
        assert float(fitness[0]) < task.no_move_fitness()
        if math.isnan(value):
            assert float(fitness[0]) < -30.0  # a NaN command is never executed and costs INVALID_PENALTY


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=6, max_size=6))
def test_fitness_is_finite_for_any_output(values: list[float]) -> None:
    task = make_servo_task("servo6dof", split="test")
    u = torch.tensor(values, dtype=torch.float64).expand(task.n_tasks, 6)
    fitness = float(task.fitness_of_motion(u))
    assert math.isfinite(fitness) and fitness <= 0.0


# ------------------------------------------------------------- fast = exact
@pytest.mark.parametrize(("dof", "compiled"), [(3, False), pytest.param(3, True, marks=pytest.mark.compiled),
                                               (6, False)])  # 6 DOF compiled: tests/test_servo_kernel.py
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_fast_fitness_path_equals_the_geometric_one(dof: int, dtype: torch.dtype, compiled: bool) -> None:
    task = ServoTask(dof=dof, split="test", dtype=dtype, compiled=compiled)
    generator = torch.Generator().manual_seed(dof)
    u = torch.randn(12, task.n_tasks, dof, generator=generator, dtype=torch.float64).to(dtype)
    u = u * torch.tensor([0.01, 0.1, 0.3, 1.0, 3.0, 30.0] * 2, dtype=dtype)[:, None, None]
    u[3, 5] = math.nan
    u[4, 7, 0], u[5, 2, -1] = math.inf, -math.inf
    fast = task.errors_of_motion(u)
    exact = task.task_errors(*task.move(u))
    rtol = 1e-10 if dtype == torch.float64 else 1e-3
    torch.testing.assert_close(fast, exact, rtol=rtol, atol=rtol)


@pytest.mark.parametrize("dof", [3, 6])
def test_network_outputs_in_any_layout_and_dtype_give_the_same_errors(dof: int) -> None:
    task = ServoTask(dof=dof, split="test")  # float64 simulation
    generator = torch.Generator().manual_seed(1)
    inner = 0.1 * torch.randn(5, dof, task.n_tasks, generator=generator)  # float32, the network's layout
    u = inner.transpose(1, 2)  # [P, s, dof], not contiguous
    exact = task.task_errors(*task.move(u.to(torch.float64)))
    torch.testing.assert_close(task.errors_of_motion(u), exact, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(task.errors_of_motion(u.contiguous()), exact, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(task.fitness_of_motion(u[0]), -exact[0].mean().sqrt(), rtol=1e-10, atol=1e-10)


# ------------------------------------------------------------- data sets
def test_train_and_test_differ_but_share_the_no_move_level(task3: ServoTask, task3_test: ServoTask) -> None:
    assert not torch.equal(task3.marker_points, task3_test.marker_points)
    assert torch.equal(task3.teach_points[:29], task3_test.teach_points[:29])  # same 29 teach poses
    for seed in (0, 1):
        for split in ("train", "test"):
            task = ServoTask(dof=3, split=split, seed=seed)
            assert task.n_tasks == 1023
            assert abs(task.no_move_fitness() + 0.85) < 0.01


def test_the_validation_split_is_fresh_poses_like_the_test_split(task3_test: ServoTask, task6_test: ServoTask) -> None:
    for test in (task3_test, task6_test):
        validation = ServoTask(dof=test.dof, split="validation", seed=0)
        assert validation.n_tasks == test.n_tasks == 1023
        assert not torch.equal(validation.marker_points, test.marker_points)
        assert float(camera.badness(validation.marker_points, validation.start_features).abs().max()) == 0.0
    assert abs(ServoTask(dof=3, split="validation", compiled=False).no_move_fitness() + 0.85) < 0.01


def test_set_sizes(task6: ServoTask, task6_test: ServoTask) -> None:
    assert (task6.n_tasks, task6_test.n_tasks) == (58_677, 1023)
    assert (task6.n_inputs, task6.n_outputs) == (16, 6)
    assert task6.inputs.shape == (58_677, 16) and task6.inputs.dtype == torch.float32
    assert task6.marker_points.shape == (58_677, 4, 3) and task6.desired_features.shape == (58_677, 8)


def test_every_start_pose_is_visible_and_safe(task3: ServoTask, task6: ServoTask) -> None:
    for task in (task3, task6):
        assert float(task.start_features.abs()[:, 0::2].max()) < camera.HALF_WIDTH
        assert float(task.start_features.abs()[:, 1::2].max()) < camera.HALF_HEIGHT
        assert float(camera.badness(task.marker_points, task.start_features).abs().max()) == 0.0
        assert float(camera.badness(task.teach_points, task.desired_features).abs().max()) == 0.0


def test_generation_is_deterministic_and_seeded() -> None:
    first, again = build_scene(3, "train", 7), build_scene(3, "train", 7)
    assert torch.equal(first.start_points, again.start_points)
    assert not torch.equal(first.start_points, build_scene(3, "train", 8).start_points)
    assert ServoTask(dof=3, seed=7).marker_points is not None  # the cached scene is reused
    assert servo.scene(3, "train", 7) is servo.scene(3, "train", 7)


def test_3dof_inputs_have_intrinsic_dimension_4(task3: ServoTask) -> None:
    inputs = task3.observe(task3.start_features).numpy()
    eigenvalues = np.linalg.eigvalsh(np.cov(inputs.T))[::-1]
    assert eigenvalues[3] > 1e-3 * eigenvalues[0]
    assert np.abs(eigenvalues[4:]).max() < 1e-10 * eigenvalues[0]


def test_3dof_covers_all_directions_and_depths(task3: ServoTask) -> None:
    move = task3.exact_motion() * task3.output_scale  # mm from each start to its teach pose
    for axis in range(3):
        assert float(move[:, axis].min()) < -20.0 and float(move[:, axis].max()) > 20.0
    ratio = task3.marker_points[:, 0, 2] / task3.teach_points[:, 0, 2]
    assert float(ratio.min()) < 0.7 and float(ratio.max()) > 1.5


# ---------------------------------------------------------------- evaluate
def test_evaluate_on_the_zero_minimal_network_is_the_no_move_fitness(task3: ServoTask, task6_test: ServoTask) -> None:
    for task in (task3, task6_test):
        genome = minimal(task.n_inputs, task.n_outputs)
        for dtype in (torch.float32, torch.float64):
            net = compile_genome(genome, dtype=dtype)
            weights = torch.tensor(genome.weights, dtype=dtype).expand(3, -1)
            fitness = task.evaluate(net, weights)
            assert fitness.shape == (3,) and fitness.dtype == torch.float64
            torch.testing.assert_close(fitness, torch.full((3,), task.no_move_fitness(), dtype=torch.float64))


def test_evaluate_equals_fitness_of_the_network_outputs(task3: ServoTask) -> None:
    genome = minimal(10, 3, activation="tanh")
    net = compile_genome(genome, dtype=torch.float64)
    generator = torch.Generator().manual_seed(0)
    weights = torch.randn(5, len(genome), generator=generator, dtype=torch.float64)
    expected = task3.fitness_of_motion(net(task3.inputs.double(), weights=weights))
    torch.testing.assert_close(task3.evaluate(net, weights), expected)
    with pytest.raises(ValueError, match="n_inputs"):
        task3.evaluate(compile_genome(minimal(16, 3)), torch.zeros(1, 51))


# ------------------------------------------------------------------- API
def test_api_names_configs_and_pickling(task3: ServoTask) -> None:
    train, test = make_servo_splits("servo3dof", seed=0)
    assert (train.split, test.split, train.dof) == ("train", "test", 3)
    assert torch.equal(train.inputs, task3.inputs)
    clone = pickle.loads(pickle.dumps(task3))
    assert torch.equal(clone.marker_points, task3.marker_points) and len(pickle.dumps(task3)) < 1000
    from eant_torch.tasks.registry import make_task

    assert torch.equal(make_task("servo3dof", split="test").inputs, make_servo_task("servo3dof", split="test").inputs)
    for kwargs, word in (({"dof": 4}, "dof"), ({"split": "val"}, "split"), ({"dtype": torch.int64}, "dtype")):
        with pytest.raises(ValueError, match=word):
            ServoTask(**kwargs)
    with pytest.raises(ValueError, match="name"):
        make_servo_task("servo2dof")
    with pytest.raises(ValueError, match="shape"):
        task3.move(torch.zeros(5, 3))
