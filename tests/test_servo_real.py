"""Realistic sensing and actuation, the closed-loop objective and the 6 DOF hard split of the servo task."""

from __future__ import annotations

import math

import pytest
import torch

from eant_torch.genome.linear import INPUT, Genome, minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import camera
from eant_torch.tasks.sensing import PIXEL
from eant_torch.tasks.servo import ServoTask

REAL = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.2, "turn_noise": 0.002}

# Computed with the servo code before these options existed (eager kernel, test split, seed 0):
# fitness_of_motion of 0.2 * randn commands (Generator seed = dof) and evaluate of a minimal tanh
# network with 0.3 * randn weights (seed 10 + dof).
BEFORE = {
    3: (["-0x1.b678c091becc9p-1", "-0x1.b511570e3970ep-1", "-0x1.b5ad389ee9752p-1"],
        ["-0x1.b2ad2cc0527f2p-1", "-0x1.ccc2ee0734499p-1", "-0x1.be120c40854cep-1"]),
    6: (["-0x1.d04a82d355a61p-1", "-0x1.e08db914951f7p-1", "-0x1.d5af6dc798938p-1"],
        ["-0x1.ee331b6d7d250p-1", "-0x1.eaede135873bbp-1", "-0x1.5fc2ac9a9384cp-1"]),
}


@pytest.mark.float_bits
@pytest.mark.parametrize("dof", [3, 6])
def test_with_every_option_off_the_fitness_is_bit_for_bit_unchanged(dof: int) -> None:
    task = ServoTask(dof=dof, split="test", compiled=False, objective="one_step", steps=7,
                     **{key: 0.0 for key in REAL})
    u = 0.2 * torch.randn(3, task.n_tasks, dof, generator=torch.Generator().manual_seed(dof), dtype=torch.float64)
    genome = minimal(task.n_inputs, dof, activation="tanh")
    weights = 0.3 * torch.randn(3, len(genome), generator=torch.Generator().manual_seed(10 + dof))
    motion, network = BEFORE[dof]
    assert [x.hex() for x in task.fitness_of_motion(u).tolist()] == motion
    assert [x.hex() for x in task.evaluate(compile_genome(genome), weights).tolist()] == network
    assert task.conditions.ideal and task.true_focal_length is None


# ------------------------------------------------------------ statistics
@pytest.fixture(scope="module")
def real() -> tuple[ServoTask, ServoTask]:
    return tuple(ServoTask(dof=6, split=split, compiled=False, **REAL) for split in ("test", "hard"))


def test_feature_noise_has_the_stated_sigma_and_is_fresh_at_every_look(real) -> None:
    task = real[0]
    looks = [task.sense(task.start_features, look) - task.start_features for look in range(3)]
    for noise in looks:
        assert float(noise.std()) == pytest.approx(1.0 * PIXEL, rel=0.03)
        assert abs(float(noise.mean())) < 0.05 * PIXEL
    assert PIXEL == pytest.approx(4.1667e-3, rel=1e-4) and camera.SENSOR_HEIGHT / 480 == pytest.approx(PIXEL)
    correlation = torch.corrcoef(torch.stack([looks[0].flatten(), looks[1].flatten()]))[0, 1]
    assert abs(float(correlation)) < 0.03  # independent draws per look
    # The one-step inputs are the network inputs of the noisy start image (look 0).
    torch.testing.assert_close(task.inputs, task.observe(task.start_features + looks[0]).float())


def test_focal_error_gain_error_and_move_noise_have_the_stated_statistics(real) -> None:
    task = real[0]
    factor = task.true_focal_length / task.focal_length
    assert float(factor.min()) >= 0.95 - 1e-12 and float(factor.max()) <= 1.05 + 1e-12
    assert float(factor.min()) < 0.951 and float(factor.max()) > 1.045
    assert float(factor.std()) == pytest.approx(0.05 / math.sqrt(3), rel=0.1)
    # The true camera makes the start and teach images; every marker stays on the sensor.
    torch.testing.assert_close(task.desired_features, camera.project(task.teach_points) * factor[:, None])
    assert float(camera.badness(task.marker_points, task.start_features).max()) == 0.0
    gain = task.disturbances.gain
    assert gain.shape == (task.n_tasks, 6)
    assert float(gain.min()) >= 0.97 and float(gain.max()) <= 1.03 and float(gain.std()) == pytest.approx(
        0.03 / math.sqrt(3), rel=0.1)
    noise = task.disturbances.move_noise(0)
    assert float(noise[:, :3].std()) == pytest.approx(0.2, rel=0.05)
    assert float(noise[:, 3:].std()) == pytest.approx(0.002, rel=0.05)
    # The executed move: the commanded one times the gain, plus the noise (in physical units).
    u = torch.full((task.n_tasks, 6), 0.4, dtype=torch.float64)
    moves, invalid = task.motion(u)
    torch.testing.assert_close(moves, 0.4 * task.output_scale * gain + noise)
    assert not bool(invalid.any())
    assert not torch.equal(task.disturbances.move_noise(1), noise)


def test_disturbances_are_deterministic_per_seed_and_differ_between_splits(real) -> None:
    again = ServoTask(dof=6, split="test", compiled=False, **REAL)
    first = real[0]
    assert torch.equal(first.inputs, again.inputs) and torch.equal(first.true_focal_length, again.true_focal_length)
    assert torch.equal(first.disturbances.move_noise(2), again.disturbances.move_noise(2))
    other_seed = ServoTask(dof=6, split="test", seed=1, compiled=False, **REAL)
    hard = real[1]
    for other in (other_seed, hard):
        assert not torch.equal(first.disturbances.gain, other.disturbances.gain)
        assert not torch.equal(first.disturbances.feature_noise(0), other.disturbances.feature_noise(0))
    train = ServoTask(dof=3, split="train", compiled=False, **REAL)
    test = ServoTask(dof=3, split="test", compiled=False, **REAL)
    assert not torch.equal(train.disturbances.feature_noise(0), test.disturbances.feature_noise(0))
    assert not torch.equal(train.true_focal_length, test.true_focal_length)
    genome = minimal(10, 3, activation="tanh")
    weights = 0.3 * torch.randn(2, len(genome), generator=torch.Generator().manual_seed(0))
    net = compile_genome(genome)
    assert torch.equal(test.evaluate(net, weights), test.evaluate(net, weights))  # common random numbers


def test_the_fast_kernel_equals_the_geometry_under_realistic_conditions(real) -> None:
    for task in (*real, ServoTask(dof=3, split="test", compiled=False, **REAL)):
        u = 0.3 * torch.randn(4, task.n_tasks, task.dof, generator=torch.Generator().manual_seed(1),
                              dtype=torch.float64)
        u[1, 3] = math.nan
        torch.testing.assert_close(task.errors_of_motion(u), task.task_errors(*task.move(u)), rtol=1e-10,
                                   atol=1e-10)


def test_bad_options_name_their_key() -> None:
    for key, value in (("feature_noise", -1.0), ("focal_error", 0.7), ("move_noise", math.nan),
                       ("objective", "two_step"), ("steps", 0)):
        with pytest.raises(ValueError, match=key):
            ServoTask(dof=3, split="test", **{key: value})
    with pytest.raises(ValueError, match="split"):
        ServoTask(dof=3, split="hard")


# ------------------------------------------------------------ closed loop
def _recurrent_genome(n_inputs: int, n_outputs: int) -> Genome:
    genes = []
    for j in range(n_outputs):
        genes.append({"kind": "neuron", "id": j, "inputs": n_inputs + 1, "weight": 1.0, "activation": "tanh"})
        genes += [{"kind": "input", "input": i, "weight": 0.0} for i in range(n_inputs)]
        genes.append({"kind": "jumper_recurrent", "source": j, "weight": 0.0})
    return Genome.from_genes(genes, n_inputs=n_inputs, n_outputs=n_outputs)


@pytest.mark.parametrize("dof,conditions", [(3, {}), (3, REAL), (6, REAL)])
def test_closed_loop_objective_equals_explicit_steps_with_the_network_in_between(dof: int, conditions: dict) -> None:
    steps = 4
    task = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop", steps=steps, **conditions)
    genome = _recurrent_genome(task.n_inputs, dof)
    net = compile_genome(genome, dtype=torch.float64)
    assert net.n_state == dof
    weights = 0.2 * torch.randn(3, len(genome), generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    expected = torch.zeros(3, dtype=torch.float64)
    expected_log = torch.zeros(3, dtype=torch.float64)
    points, features, state, per_step = task.marker_points, task.start_features, None, []
    for look in range(steps):
        x = task.observe(task.sense(features, look))
        u, state = net.step(x, state, weights)
        points, features, bad = task.step(u, points, look)
        rms = task.task_errors(features, bad).mean(dim=-1).sqrt()
        expected += -rms
        expected_log += -rms.log()
        per_step.append(rms)
    torch.testing.assert_close(task.evaluate(net, weights), expected / steps, rtol=1e-10, atol=1e-12)
    log = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop_log", steps=steps, **conditions)
    torch.testing.assert_close(log.evaluate(net, weights), expected_log / steps, rtol=1e-10, atol=1e-12)
    floor = float(torch.stack(per_step).median())  # some steps below it, some above
    floored = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop_log", steps=steps,
                        log_floor=floor, **conditions)
    expected_floored = sum(-rms.clamp_min(floor).log() for rms in per_step) / steps
    torch.testing.assert_close(floored.evaluate(net, weights), expected_floored, rtol=1e-10, atol=1e-12)
    gain = log.evaluate(net, weights) - floored.evaluate(net, weights)  # the precision below the floor
    assert (gain >= 0).all() and (gain > 0).any()
    weighted = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop", steps=steps,
                         one_step_weight=0.25, **conditions)
    one = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop", steps=1, **conditions)
    torch.testing.assert_close(weighted.evaluate(net, weights),
                               0.75 * expected / steps + 0.25 * one.evaluate(net, weights), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("value", [-0.1, 1.5, "half", True])
def test_one_step_weight_is_checked(value) -> None:
    with pytest.raises(ValueError, match="one_step_weight"):
        ServoTask(dof=3, compiled=False, objective="closed_loop", one_step_weight=value)


@pytest.mark.parametrize("value", [-0.01, float("inf"), "0.01", True])
def test_log_floor_is_checked(value) -> None:
    with pytest.raises(ValueError, match="log_floor"):
        ServoTask(dof=3, compiled=False, objective="closed_loop_log", log_floor=value)


def test_closed_loop_with_one_step_is_the_one_step_fitness_and_rewards_converging() -> None:
    one = ServoTask(dof=3, split="test", compiled=False)
    loop1 = ServoTask(dof=3, split="test", compiled=False, objective="closed_loop", steps=1)
    loop5 = ServoTask(dof=3, split="test", compiled=False, objective="closed_loop", steps=5)
    genome = minimal(10, 3)  # linear: u = W x
    net = compile_genome(genome, dtype=torch.float64)
    # A linear controller fitted to the exact move converges; the same at a tenth of the gain stalls (slowly).
    inputs, target = one.inputs.double(), one.exact_motion()
    solution = torch.linalg.lstsq(inputs, target).solution  # [10, 3]
    weights = torch.tensor(genome.weights, dtype=torch.float64).repeat(2, 1)
    inputs_of = [i for i, k in enumerate(genome.kind) if k == INPUT]
    for j in range(3):
        weights[:, inputs_of[10 * j : 10 * j + 10]] = solution[:, j]
    weights[1, inputs_of] *= 0.1
    torch.testing.assert_close(loop1.evaluate(net, weights), one.evaluate(net, weights), rtol=1e-12, atol=0)
    fitness = loop5.evaluate(net, weights)
    assert float(fitness[0]) > float(one.evaluate(net, weights)[0]) > float(fitness[1])


# ------------------------------------------------------------ hard split
def test_hard_split_has_the_stated_rotations_and_every_start_is_visible(real) -> None:
    for task in (ServoTask(dof=6, split="hard", compiled=False), real[1]):
        rotation = task.start_rotation
        bounds = torch.tensor([0.5, 0.5, math.pi / 2], dtype=torch.float64)
        assert bool((rotation.abs() <= bounds + 1e-12).all())
        assert bool((rotation.abs().amax(dim=0) > 0.98 * bounds).all())
        assert float((rotation[:, 2].abs() > math.pi / 4).double().mean()) == pytest.approx(0.5, abs=0.05)
        # The start camera is the teach camera rotated by exactly these angles (Kabsch on the marker points).
        start, teach = task.marker_points, task.teach_points
        left, _, right_t = torch.linalg.svd((teach - teach.mean(1, keepdim=True)).mT
                                            @ (start - start.mean(1, keepdim=True)))
        sign = torch.linalg.det(left @ right_t)  # coplanar markers: pick the proper rotation
        flip = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=-1))
        torch.testing.assert_close(left @ flip @ right_t, camera.rotation_matrix(*rotation.unbind(-1)), atol=1e-9, rtol=0)
        assert float(camera.badness(task.marker_points, task.start_features).max()) == 0.0
        ratio = start[..., 2].mean(1) / teach[..., 2].mean(1)
        assert float(ratio.min()) < 0.6 and float(ratio.max()) > 1.8
    assert ServoTask(dof=6, split="test", compiled=False).start_rotation is None


def test_hard_train_split_is_drawn_like_the_hard_split_from_a_stream_of_its_own() -> None:
    hard, train = (ServoTask(dof=6, split=split, compiled=False, **REAL) for split in ("hard", "hard_train"))
    assert train.n_tasks == 58_677 and float(camera.badness(train.marker_points, train.start_features).max()) == 0.0
    bounds = torch.tensor([0.5, 0.5, math.pi / 2], dtype=torch.float64)
    for rotation in (hard.start_rotation, train.start_rotation):
        assert bool((rotation.abs() <= bounds + 1e-12).all())
        assert float((rotation[:, 2].abs() > math.pi / 4).double().mean()) == pytest.approx(0.5, abs=0.05)
    assert not bool(torch.isin(train.start_rotation[:, 2], hard.start_rotation[:, 2]).any())  # no hard pose reused
    with pytest.raises(ValueError, match="split"):
        ServoTask(dof=3, split="hard_train")


def test_float32_simulation_is_exact_enough_on_6dof_and_named_in_the_config() -> None:
    genome = minimal(16, 6)
    net = compile_genome(genome)
    weights = 0.05 * torch.randn(4, len(genome), generator=torch.Generator().manual_seed(0))
    fitness = {name: ServoTask(dof=6, split="test", dtype=name, compiled=False).evaluate(net, weights)
               for name in ("float32", "float64")}
    torch.testing.assert_close(fitness["float32"], fitness["float64"], rtol=1e-6, atol=0)
    with pytest.raises(ValueError, match="task.dtype"):
        ServoTask(dof=3, dtype="float16")
