"""GymTask: spaces to inputs/outputs, batched vector-env episodes with masking, determinism."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch import nn

gymnasium = pytest.importorskip("gymnasium")

from eant_torch.tasks.gym import GymTask  # noqa: E402


class LinearNet(nn.Module):
    """A contract-following stateless network: ``y = x @ A_p`` with ``W[p] = A_p.flatten()``, plus a step counter."""

    def __init__(self, n_inputs: int, n_outputs: int):
        super().__init__()
        self.n_inputs, self.n_outputs, self.n_weights = n_inputs, n_outputs, n_inputs * n_outputs

    def step(self, x, state=None, weights=None):
        a = weights.view(-1, self.n_inputs, self.n_outputs)
        return torch.einsum("pbi,pio->pbo", x, a), (0 if state is None else state) + 1


# CartPole-v1 observation: x, x_dot, theta, theta_dot; action 1 pushes right (+x).
BALANCER = torch.tensor([[0.0, 0.0, 1.0, 1.0]], dtype=torch.float64)  # push where the pole leans and moves
WRONG_WAY = -BALANCER


def test_cartpole_spaces_and_a_hand_written_controller():
    task = GymTask(env_id="CartPole-v1", episodes=3, seed=1)
    assert (task.n_inputs, task.n_outputs) == (4, 1)
    net = LinearNet(4, 1)
    fitness = task.evaluate(net, torch.cat([BALANCER, WRONG_WAY, torch.zeros(1, 4, dtype=torch.float64)]))
    assert fitness.shape == (3,) and fitness.dtype == torch.float64
    assert fitness[0] > 450  # near the 500-step limit
    assert fitness[1] < 30 and fitness[2] < 30  # pushing the wrong way / always left falls at once
    assert task.mean_return(net, BALANCER[0], episodes=10) > 450


def test_evaluation_is_deterministic_and_batched_like_one_at_a_time():
    task = GymTask(env_id="CartPole-v1", episodes=4, seed=7)
    net = LinearNet(4, 1)
    rng = np.random.default_rng(0)
    weights = torch.tensor(rng.normal(size=(6, 4)))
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
    net = LinearNet(4, 1)
    weights = torch.cat([BALANCER, WRONG_WAY, 0.05 * BALANCER + torch.tensor([[0.0, -0.2, 0.0, 0.0]])])
    got = task._returns(net, weights, task.episode_seeds(3))
    env = gymnasium.make("CartPole-v1", max_episode_steps=60)
    for p in range(3):
        for e, seed in enumerate(task.episode_seeds(3)):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                action = int(float(np.asarray(obs, dtype=np.float64) @ weights[p].numpy()) > 0)
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            assert got[p, e] == total
    assert got[0].tolist() == [60.0] * 3 and got[1].max() < 30


def test_box_action_env_shapes_and_scaling():
    task = GymTask(env_id="Pendulum-v1", episodes=2, max_episode_steps=20)
    assert (task.n_inputs, task.n_outputs) == (3, 1)
    y = np.array([[-5.0], [-0.5], [0.0], [1.0], [7.0]])
    np.testing.assert_allclose(task._actions(y)[:, 0], [-2.0, -1.0, 0.0, 2.0, 2.0])
    net = LinearNet(3, 1)
    fitness = task.evaluate(net, torch.zeros(5, 3))
    assert fitness.shape == (5,) and torch.all(fitness < 0)  # Pendulum rewards are costs
    assert torch.all(fitness == fitness[0])  # same episodes, same (zero) controller
    report = task.report(net, torch.zeros(3))
    assert set(report) == {"env_id", "train_return", "episodes", "fresh_return_100"}


def test_discrete_argmax_for_more_than_two_actions():
    task = GymTask(env_id="Acrobot-v1", episodes=1, max_episode_steps=15)
    assert (task.n_inputs, task.n_outputs) == (6, 3)
    np.testing.assert_array_equal(task._actions(np.array([[0.1, 0.5, -1.0], [2.0, 0.0, 0.0]])), [1, 0])
    fitness = task.evaluate(LinearNet(6, 3), torch.zeros(2, 18, dtype=torch.float32))
    assert fitness.tolist() == [-15.0, -15.0]  # the time limit truncates: -1 per step


def test_pickles_as_its_arguments_and_refuses_bad_input():
    task = GymTask(env_id="CartPole-v1", episodes=2)
    task.evaluate(LinearNet(4, 1), BALANCER)  # builds a vector env, which must not be pickled
    clone = pickle.loads(pickle.dumps(task))
    assert (clone.env_id, clone.episodes, clone.n_inputs) == ("CartPole-v1", 2, 4)
    with pytest.raises(ValueError, match="env_id"):
        GymTask(env_id="NoSuchEnv-v0")
    with pytest.raises(ValueError, match="episodes"):
        GymTask(env_id="CartPole-v1", episodes=0)
    with pytest.raises(ValueError, match="n_inputs"):
        task.evaluate(LinearNet(3, 1), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="weights"):
        task.evaluate(LinearNet(4, 1), torch.zeros(4))
