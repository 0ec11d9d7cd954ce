"""GymTask: spaces to inputs/outputs, batched vector-env episodes with masking, determinism."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome

gymnasium = pytest.importorskip("gymnasium")

from eant_torch.tasks.gym import GymTask  # noqa: E402


def linear_net(n_inputs: int, n_outputs: int, dtype=torch.float64):
    """The minimal genome's network: output j = W[N_j] * sum_i W[I_ij] x_i."""
    return compile_genome(minimal(n_inputs, n_outputs), dtype=dtype)


# CartPole-v1 observation: x, x_dot, theta, theta_dot; action 1 pushes right (+x).
# Weights of minimal(4, 1): [output neuron, x, x_dot, theta, theta_dot].
BALANCER = torch.tensor([[1.0, 0.0, 0.0, 1.0, 1.0]], dtype=torch.float64)  # push where the pole leans and moves
WRONG_WAY = BALANCER * torch.tensor([1.0, -1, -1, -1, -1], dtype=torch.float64)


def test_cartpole_spaces_and_a_hand_written_controller():
    task = GymTask(env_id="CartPole-v1", episodes=3, seed=1)
    assert (task.n_inputs, task.n_outputs) == (4, 1)
    net = linear_net(4, 1)
    fitness = task.evaluate(net, torch.cat([BALANCER, WRONG_WAY, torch.zeros(1, 5, dtype=torch.float64)]))
    assert fitness.shape == (3,) and fitness.dtype == torch.float64
    assert fitness[0] > 450  # near the 500-step limit
    assert fitness[1] < 30 and fitness[2] < 30  # pushing the wrong way / always left falls at once
    assert task.mean_return(net, BALANCER[0], episodes=10) > 450


def test_evaluation_is_deterministic_and_batched_like_one_at_a_time():
    task = GymTask(env_id="CartPole-v1", episodes=4, seed=7)
    net = linear_net(4, 1)
    rng = np.random.default_rng(0)
    weights = torch.tensor(rng.normal(size=(6, 5)))
    first = task.evaluate(net, weights)
    torch.testing.assert_close(task.evaluate(net, weights), first, rtol=0, atol=0)
    one_at_a_time = torch.cat([task.evaluate(net, weights[i:i + 1]) for i in range(6)])
    torch.testing.assert_close(one_at_a_time, first, rtol=0, atol=0)
    again = GymTask(env_id="CartPole-v1", episodes=4, seed=7).evaluate(net, weights)
    torch.testing.assert_close(again, first, rtol=0, atol=0)
    other = GymTask(env_id="CartPole-v1", episodes=4, seed=8).evaluate(net, weights)
    assert not torch.equal(other, first)  # the seed picks the episodes


def test_returns_are_masked_after_each_episode_ends():
    # With episodes of very different lengths in one vector env, each slot's return must
    # equal that episode's own length (CartPole pays 1 per step), as in a plain env loop.
    task = GymTask(env_id="CartPole-v1", episodes=3, max_episode_steps=60, seed=3)
    net = linear_net(4, 1)
    angle_only = torch.tensor([[1.0, 0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)  # lasts 40-50 steps
    weights = torch.cat([BALANCER, WRONG_WAY, angle_only])
    got = task.evaluate(net, weights)  # mean return over the 3 episodes
    env = gymnasium.make("CartPole-v1", max_episode_steps=60)
    expected = np.zeros((3, 3))
    for p in range(3):
        for e, seed in enumerate(task.episode_seeds(3)):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                w = weights[p].numpy()
                action = int(w[0] * float(np.asarray(obs, dtype=np.float64) @ w[1:]) > 0)
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            expected[p, e] = total
    np.testing.assert_array_equal(got.numpy(), expected.mean(axis=1))
    assert expected[0].tolist() == [60.0] * 3 and expected[1].max() < 30 and 30 < expected[2].min() < 60


def test_box_action_env_shapes_and_scaling():
    task = GymTask(env_id="Pendulum-v1", episodes=2, max_episode_steps=20)
    assert (task.n_inputs, task.n_outputs) == (3, 1)
    y = np.array([[-5.0], [-0.5], [0.0], [1.0], [7.0]])
    np.testing.assert_allclose(task._actions(y)[:, 0], [-2.0, -1.0, 0.0, 2.0, 2.0])
    net = linear_net(3, 1, dtype=torch.float32)
    fitness = task.evaluate(net, torch.zeros(5, 4))
    assert fitness.shape == (5,) and torch.all(fitness < 0)  # Pendulum rewards are costs
    assert torch.all(fitness == fitness[0])  # same episodes, same (zero) controller
    report = task.report(net, torch.zeros(4))
    assert set(report) == {"env_id", "train_return", "episodes", "fresh_return_100"}


def test_discrete_argmax_for_more_than_two_actions():
    task = GymTask(env_id="Acrobot-v1", episodes=1, max_episode_steps=15)
    assert (task.n_inputs, task.n_outputs) == (6, 3)
    np.testing.assert_array_equal(task._actions(np.array([[0.1, 0.5, -1.0], [2.0, 0.0, 0.0]])), [1, 0])
    fitness = task.evaluate(linear_net(6, 3), torch.zeros(2, 21, dtype=torch.float32))
    assert fitness.tolist() == [-15.0, -15.0]  # the time limit truncates: -1 per step


def test_pickles_as_its_arguments_and_refuses_bad_input():
    task = GymTask(env_id="CartPole-v1", episodes=2)
    task.evaluate(linear_net(4, 1), BALANCER)  # builds a vector env, which must not be pickled
    clone = pickle.loads(pickle.dumps(task))
    assert (clone.env_id, clone.episodes, clone.n_inputs) == ("CartPole-v1", 2, 4)
    with pytest.raises(ValueError, match="env_id"):
        GymTask(env_id="NoSuchEnv-v0")
    with pytest.raises(ValueError, match="episodes"):
        GymTask(env_id="CartPole-v1", episodes=0)
    with pytest.raises(ValueError, match="n_inputs"):
        task.evaluate(linear_net(3, 1), torch.zeros(1, 4))
    with pytest.raises(ValueError, match="weights"):
        task.evaluate(linear_net(4, 1), torch.zeros(5))
