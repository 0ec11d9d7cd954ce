"""Pole balancing: physics against hand and independent calculations, episodes, fitness, batching."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
import torch

from eant_torch.genome.linear import Genome, minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import cartpole_physics as cp
from eant_torch.tasks import pole
from eant_torch.tasks.pole import PoleTask, generalisation_starts, gruau_fitness, jiggle

DEG = math.pi / 180

# Discrete-time LQR gains (force = -K @ state) for the standard double pole, from the
# frictionless linearisation of cp.simulate about the upright state with Q = diag(1, 1, 100,
# 1, 100, 1), R = 0.01 (Riccati iteration). Only test fixtures: a known good controller.
LQR_K = np.array([2.50334105, 6.34889207, 139.43816057, 36.05306963, -83.68345009, -7.02556941])


def controller(a, b=None, *, dtype=torch.float64):
    """A compiled genome computing ``y_t = a . x_t`` (+ ``b . x_{t-1}``) and its weights ``[1, L]``.

    Without ``b``: the minimal genome ``N0 I0 I1 ...``. With ``b``: each input
    ``j`` feeds a linear hidden neuron ``N(j+1)`` (gene weight ``a_j``) that a
    recurrent jumper (weight ``b_j``) reads one step later.
    """
    a = [float(v) for v in a]
    if b is None:
        genome = minimal(len(a), 1).with_weights([1.0, *a])
    else:
        genes = [{"kind": "neuron", "id": 0, "inputs": 2 * len(a), "weight": 1.0, "activation": "linear"}]
        for j, weight in enumerate(a):
            genes += [{"kind": "neuron", "id": j + 1, "inputs": 1, "weight": weight, "activation": "linear"},
                      {"kind": "input", "input": j, "weight": 1.0}]
        genes += [{"kind": "jumper_recurrent", "source": j + 1, "weight": float(w)} for j, w in enumerate(b)]
        genome = Genome.from_genes(genes, n_inputs=len(a), n_outputs=1)
    return compile_genome(genome, dtype=dtype), torch.tensor(genome.weights, dtype=dtype)[None]


def lqr_controller(task: PoleTask, *, dtype=torch.float64):
    """The LQR force ``-K s`` as a network output ``y = -K s / 5`` (the force is ~5 y near 0).

    Without velocity inputs (DPNV) the velocities come from finite differences
    of the positions, ``v ~ (s_t - s_{t-1}) / 0.02``, through recurrent jumpers.
    """
    scales = np.array(task.variant.scales)
    gains = -LQR_K / 5.0
    if task.n_inputs != 3:
        return controller(gains[list(task.variant.columns)] * scales, dtype=dtype)
    pos, vel = gains[0::2] * scales, gains[1::2] * scales / 0.02  # inputs x, theta1, theta2
    return controller(pos + vel, -vel, dtype=dtype)


# ------------------------------------------------------------------ physics
def wieland_reference(s: np.ndarray, force: float, p: cp.CartPoleParams) -> np.ndarray:
    """Wieland's equations written out independently (gravity as -9.8, as in Gruau et al.)."""
    g = -p.gravity
    x_dot, poles = s[1], [(s[2 + 2 * i], s[3 + 2 * i], m, l) for i, (m, l) in enumerate(zip(p.pole_masses, p.half_lengths))]
    eff_force = sum(m * l * w**2 * math.sin(th) + 0.75 * m * math.cos(th) * (p.pole_friction * w / (m * l) + g * math.sin(th))
                    for th, w, m, l in poles)
    eff_mass = sum(m * (1 - 0.75 * math.cos(th) ** 2) for th, w, m, l in poles)
    x_acc = (force - p.cart_friction * np.sign(x_dot) + eff_force) / (p.cart_mass + eff_mass)
    out = np.zeros(6)
    out[0], out[1] = x_dot, x_acc
    for i, (th, w, m, l) in enumerate(poles):
        out[2 + 2 * i] = w
        out[3 + 2 * i] = -0.75 / l * (x_acc * math.cos(th) + g * math.sin(th) + p.pole_friction * w / (m * l))
    return out


def test_sin_cos_is_accurate_and_the_same_on_floats_and_arrays():
    """Within 2 ulp of libm (whose own error is under 1 ulp) up to |x| = 1e5; the same bits on both kinds."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(scale=0.1, size=2000), rng.uniform(-7, 7, 2000), rng.uniform(-1e5, 1e5, 500),
                        [0.0, math.pi / 4, -math.pi / 2, math.pi, 3 * math.pi / 2]])
    s, c = cp.sin_cos(x)
    np.testing.assert_array_less(np.abs(s - np.sin(x)), 2.01 * np.spacing(np.abs(np.sin(x))) + 1e-300)
    np.testing.assert_array_less(np.abs(c - np.cos(x)), 2.01 * np.spacing(np.abs(np.cos(x))) + 1e-300)
    assert all(cp.sin_cos(float(v)) == (a, b) for v, a, b in zip(x[::7], s[::7], c[::7]))
    rows = cp._sin_cos_rows(x)  # compiled by numba where it is installed: still the same bits
    np.testing.assert_array_equal(rows[0], s)
    np.testing.assert_array_equal(rows[1], c)
    assert all(cp._sin_cos_float(float(v)) == (a, b) for v, a, b in zip(x[::7], s[::7], c[::7]))
    assert all(math.isnan(v) for v in cp.sin_cos(math.nan) + cp.sin_cos(math.inf))
    assert cp.sin_cos(0.0) == (0.0, 1.0) and cp.sin_cos(math.pi / 2)[0] == 1.0


def test_derivatives_at_rest_by_hand():
    # upright, at rest: x_acc = F / (M + m1/4 + m2/4), theta_i_acc = -3/4 x_acc / l_i
    d = cp.derivatives(np.zeros((1, 6)), np.array([10.0]))[0]
    x_acc = 10.0 / 1.0275
    np.testing.assert_allclose(d, [0, x_acc, 0, -0.75 * x_acc / 0.5, 0, -0.75 * x_acc / 0.05], rtol=1e-14)
    # tilted long pole, no force: gravity tips it further (theta_acc > 0), the cart is pushed back
    d = cp.derivatives(np.array([[0, 0, 0.1, 0, 0, 0]]), np.zeros(1))[0]
    assert d[3] > 0 and d[1] < 0


@pytest.mark.parametrize("params", [cp.DOUBLE_POLE, cp.SINGLE_POLE])
def test_derivatives_match_independent_code(params):
    rng = np.random.default_rng(1)
    states = rng.normal(scale=[1, 1, 0.3, 1, 0.3, 2], size=(20, 6))
    forces = rng.uniform(-10, 10, size=20)
    got = cp.derivatives(states, forces, params)
    want = np.stack([wieland_reference(s, f, params) for s, f in zip(states, forces)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_single_pole_without_friction_matches_gymnasium_cartpole():
    gym_cartpole = pytest.importorskip("gymnasium.envs.classic_control.cartpole")
    env = gym_cartpole.CartPoleEnv()
    env.reset(seed=0)
    frictionless = dataclasses.replace(cp.SINGLE_POLE, cart_friction=0.0, pole_friction=0.0)
    rng = np.random.default_rng(2)
    for _ in range(10):
        s = rng.normal(scale=[0.5, 0.5, 0.1, 0.5], size=4)
        for action, force in ((0, -10.0), (1, 10.0)):
            env.unwrapped.state = s.copy()
            env.unwrapped.steps_beyond_terminated = None
            env.step(action)
            new = np.asarray(env.unwrapped.state)
            tau = env.unwrapped.tau  # Euler: v' = v + tau * acc
            gym_acc = np.array([(new[1] - s[1]) / tau, (new[3] - s[3]) / tau])
            ours = cp.derivatives(np.concatenate([s, [0, 0]])[None], np.array([force]), frictionless)[0]
            np.testing.assert_allclose(ours[[1, 3]], gym_acc, rtol=1e-9, atol=1e-9)


def test_rk4_conserves_energy_without_friction_and_force():
    p = dataclasses.replace(cp.DOUBLE_POLE, cart_friction=0.0, pole_friction=0.0)

    def energy(s):  # cart plus two uniform rods (inertia m l^2 / 3 about the centre)
        e = 0.5 * p.cart_mass * s[1] ** 2
        for i, (m, l) in enumerate(zip(p.pole_masses, p.half_lengths)):
            th, w = s[2 + 2 * i], s[3 + 2 * i]
            e += 0.5 * m * ((s[1] + l * w * math.cos(th)) ** 2 + (l * w * math.sin(th)) ** 2)
            e += 0.5 * m * l * l / 3 * w * w + m * p.gravity * l * math.cos(th)
        return e

    s = np.array([[0.1, 0.3, 0.2, -0.5, -0.1, 1.0]])
    e0 = energy(s[0])
    for _ in range(100):
        s = cp.simulate(s, np.zeros(1), p)
    assert abs(energy(s[0]) - e0) < 1e-6 * e0
    assert abs(s[0, 2] - 0.2) > 0.1  # it did move


def test_simulate_scalar_and_array_paths_agree():
    rng = np.random.default_rng(3)
    for params in (cp.DOUBLE_POLE, cp.SINGLE_POLE):
        states = rng.normal(scale=0.2, size=(3 * cp.SCALAR_ROWS, 6))
        forces = rng.uniform(-10, 10, size=len(states))
        batched = cp.simulate(states, forces, params)  # numpy path
        one_by_one = np.concatenate([cp.simulate(states[i:i + 1], forces[i:i + 1], params) for i in range(len(states))])
        np.testing.assert_allclose(batched, one_by_one, rtol=1e-13, atol=1e-15)
        if params.n_poles == 1:
            np.testing.assert_array_equal(batched[:, 4:], states[:, 4:])  # absent pole untouched


def test_simulate_rejects_bad_shapes():
    with pytest.raises(ValueError, match="state"):
        cp.simulate(np.zeros((2, 4)), np.zeros(2))
    with pytest.raises(ValueError, match="force"):
        cp.simulate(np.zeros((2, 6)), np.zeros(3))
    with pytest.raises(ValueError, match="half_lengths"):
        cp.CartPoleParams(pole_masses=(0.1,), half_lengths=(0.5, 0.05))


def test_failure_bounds():
    limit = 36 * DEG
    states = np.zeros((6, 6))
    states[1, 0] = 2.4
    states[2, 0] = -2.4001
    states[3, 2] = limit
    states[4, 4] = -limit - 1e-6
    states[5, 3] = np.nan
    states[5, 2] = np.nan
    np.testing.assert_array_equal(cp.failed(states, n_poles=2, angle_limit=limit), [0, 0, 1, 0, 1, 1])
    single = np.zeros((2, 6))
    single[0, 4] = 1.0  # the absent second pole is ignored
    single[1, 2] = 12.5 * DEG
    np.testing.assert_array_equal(cp.failed(single, n_poles=1, angle_limit=12 * DEG), [0, 1])


# ----------------------------------------------------------------- episodes
def test_episode_ends_when_the_cart_or_a_pole_crosses_the_bound():
    task = PoleTask(variant="double_pole")
    net, weights = controller([1000.0, 0, 0, 0, 0, 0])  # y = 1000 x / 4.8: a hard push once the cart moves
    steps = int(task.balanced_steps(net, weights, max_steps=1000)[0])
    trajectory = task.trajectory(net, weights[0], max_steps=1000)
    assert 0 < steps < 1000 and len(trajectory) == steps + 2
    bad = cp.failed(trajectory, n_poles=2, angle_limit=36 * DEG)
    assert not bad[:-1].any() and bad[-1]
    # replaying the network's forces by hand gives the same states
    state = trajectory[:1]
    for t in range(steps + 1):
        y = 1000.0 * state[0, 0] / 4.8
        state = cp.simulate(state, np.array([10 * math.tanh(y / 2)]))
        np.testing.assert_allclose(state[0], trajectory[t + 1], rtol=1e-12, atol=1e-12)


def test_zero_controller_drops_the_poles_and_lqr_balances():
    task = PoleTask(variant="double_pole", max_steps=3000)
    net, weights = lqr_controller(task)
    fallen = int(task.evaluate(net, torch.zeros_like(weights))[0])
    assert 10 < fallen < 200  # the long pole falls from 1 degree within a few seconds
    assert float(task.evaluate(net, weights)[0]) == 3000


def test_generalisation_grid_is_the_standard_625_starts():
    starts = generalisation_starts()
    assert starts.shape == (625, 6)
    assert len(np.unique(starts, axis=0)) == 625
    expected = {
        0: [-1.944, -1.08, 0.0, 1.08, 1.944],  # x, m
        1: [-1.215, -0.675, 0.0, 0.675, 1.215],  # x_dot, m/s
        2: [v * 0.06283152 for v in (-0.9, -0.5, 0.0, 0.5, 0.9)],  # theta1: 0.06283152 rad = 3.6 deg
        3: [v * 0.15009752 for v in (-0.9, -0.5, 0.0, 0.5, 0.9)],  # theta1_dot: 8.6 deg/s
    }
    for column, values in expected.items():
        np.testing.assert_allclose(np.unique(starts[:, column]), values, atol=1e-12)
        assert np.all(np.bincount(np.searchsorted(np.unique(starts[:, column]), starts[:, column])) == 125)
    assert not starts[:, 4:].any()
    np.testing.assert_allclose(starts[1], [-1.944, -1.215, -0.9 * 0.06283152, -0.5 * 0.15009752, 0, 0])


def test_batched_episodes_equal_one_at_a_time():
    task = PoleTask(variant="double_pole_nv")
    net, base = lqr_controller(task)
    rng = np.random.default_rng(4)
    weights = torch.cat([base * torch.tensor(1 + 0.3 * rng.normal(size=base.shape)) for _ in range(12)]
                        + [torch.zeros_like(base)])
    batched = task.evaluate(net, weights)
    single = torch.cat([task.evaluate(net, weights[i:i + 1]) for i in range(len(weights))])
    torch.testing.assert_close(batched, single, rtol=1e-12, atol=0)
    assert len(set(batched.tolist())) > 3  # the candidates really differ
    steps = task.balanced_steps(net, weights, max_steps=500)
    assert steps.tolist() == [int(task.balanced_steps(net, w[None], max_steps=500)[0]) for w in weights]


def test_gruau_fitness_formula_on_a_hand_made_trajectory():
    states = np.zeros((150, 6))
    states[:, 0] = 0.1  # |x| = 0.1 everywhere
    states[-100:, 2] = -0.02  # |theta1| = 0.02 in the last 100
    states[:, 4:] = 5.0  # the short pole does not count
    np.testing.assert_allclose(jiggle(states[-1]), 0.12)
    total = jiggle(states[-100:]).sum()
    np.testing.assert_allclose(total, 12.0)
    np.testing.assert_allclose(gruau_fitness(150, total), 0.1 * 0.15 + 0.9 * 0.75 / 12.0)
    np.testing.assert_allclose(gruau_fitness(99, 1.0), 0.1 * 0.099)  # under 100 steps: no f2
    np.testing.assert_allclose(gruau_fitness(np.array([1000, 0]), np.array([7.5, 3.0])), [0.1 + 0.09, 0.0])


def test_gruau_fitness_of_an_episode_matches_its_trajectory():
    task = PoleTask(variant="double_pole_nv")
    net, good = lqr_controller(task)
    drifting = good.clone()
    drifting[0, [1, 7]] = 0  # no cart-position feedback: leaves the track after a few hundred steps
    for weights in (good, drifting):
        trajectory = task.trajectory(net, weights[0])
        balanced = len(trajectory) - 1 - int(cp.failed(trajectory[-1:], n_poles=2, angle_limit=36 * DEG)[0])
        want = gruau_fitness(balanced, jiggle(trajectory[1 + balanced - 100: 1 + balanced]).sum())
        assert float(task.evaluate(net, weights)[0]) == pytest.approx(float(want), rel=1e-12)
        assert balanced >= 100
    assert 100 < len(task.trajectory(net, drifting[0])) < 1000


def test_dpnv_solved_with_recurrent_velocity_estimates(monkeypatch):
    monkeypatch.setattr(pole, "SOLVE_STEPS", 5000)  # the real 100,000 steps take ~15 s
    task = PoleTask(variant="double_pole_nv")
    net, weights = lqr_controller(task)
    weights = weights[0]
    score = task.generalisation_score(net, weights)
    assert 200 <= score <= 625
    assert task.is_solved(net, weights)
    assert not task.is_solved(net, torch.zeros_like(weights))
    static = weights.clone()
    static[7:] = 0  # no recurrent jumpers, no memory: cannot balance without velocities
    assert not task.is_solved(net, static)
    report = task.report(net, weights)
    assert report["generalisation"] == score and report["balanced_steps"] == 1000
    assert report["fitness"] == pytest.approx(float(task.evaluate(net, weights[None])[0]))


def test_single_pole_and_double_pole_solve_criterion(monkeypatch):
    monkeypatch.setattr(pole, "SOLVE_STEPS", 2000)
    for variant in ("single_pole", "double_pole"):
        task = PoleTask(variant=variant)
        if variant == "double_pole":
            net, weights = lqr_controller(task)
        else:  # a PD controller: push towards the side the pole leans to
            net, weights = controller([0.5, 1.0, 20.0, 5.0])
        assert task.is_solved(net, weights[0])
        assert int(task.balanced_steps(net, weights, max_steps=2000)[0]) == 2000
        assert not task.is_solved(net, torch.zeros_like(weights[0]))


def test_force_maps():
    logistic = PoleTask(variant="double_pole")
    clip = PoleTask(variant="double_pole", force_map="clip")
    y = np.array([-1e6, -2.0, 0.0, 0.25, 3.0])
    np.testing.assert_allclose(logistic._force(y), (1 / (1 + np.exp(-np.clip(y, -700, 700))) - 0.5) * 20)
    np.testing.assert_allclose(clip._force(y), [-10.0, -10.0, -10.0, -5.0, 10.0])


def test_float32_network_and_numpy_weights():
    task = PoleTask(variant="double_pole", max_steps=300)
    net32, w32 = lqr_controller(task, dtype=torch.float32)
    assert int(task.balanced_steps(net32, w32, max_steps=300)[0]) == 300
    assert task.evaluate(net32, w32).dtype == torch.float64
    torch.testing.assert_close(task.evaluate(net32, w32.double()), task.evaluate(net32, w32))  # cast to the net's
    from_numpy = task.report(net32, w32[0].double().numpy())
    assert from_numpy == task.report(net32, w32[0])
    assert from_numpy["balanced_steps"] == 300 and from_numpy["fitness"] == 300.0


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="variant"):
        PoleTask(variant="triple_pole")
    with pytest.raises(ValueError, match="max_steps"):
        PoleTask(variant="double_pole", max_steps=0)
    with pytest.raises(ValueError, match="max_steps"):
        PoleTask(variant="double_pole_nv", max_steps=50)
    with pytest.raises(ValueError, match="force_map"):
        PoleTask(force_map="sign")
    with pytest.raises(TypeError, match="keyword"):
        PoleTask("double_pole")
    task = PoleTask(variant="double_pole")
    with pytest.raises(ValueError, match="n_inputs"):
        task.evaluate(controller([0.0] * 3)[0], torch.zeros(2, 4))
    net, _ = controller([0.0] * 6)
    with pytest.raises(ValueError, match="weights"):
        task.evaluate(net, torch.zeros(2, 8))
    with pytest.raises(ValueError, match="weights_1d"):
        task.generalisation_score(net, torch.zeros(2, 7))


def test_pickles_as_its_arguments():
    task = PoleTask(variant="single_pole", max_steps=500)
    clone = pickle.loads(pickle.dumps(task))
    assert (clone.variant.name, clone.max_steps, clone.n_inputs) == ("single_pole", 500, 4)


@pytest.mark.parametrize("variant", ["single_pole", "double_pole", "double_pole_nv"])
def test_each_pole_task_config_builds_its_variant(variant):
    from eant_torch.tasks.registry import make_task

    task = make_task(variant)  # conf/task/<variant>.yaml, composed with its defaults list
    assert isinstance(task, PoleTask) and task.variant.name == variant
