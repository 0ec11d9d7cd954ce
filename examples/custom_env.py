"""A Gymnasium environment of your own: pass the class (or an instance) to evolve.

    python examples/custom_env.py      (EANT_EXAMPLE_BUDGET=N: N fitness evaluations)
"""

import os

import gymnasium
import numpy as np

import eant_torch

BUDGET = int(os.environ.get("EANT_EXAMPLE_BUDGET", 5_000))


class Thermostat(gymnasium.Env):
    """Hold a room at 21 degrees: observe the error and its change, heat or cool by up to 1 degree a step."""

    observation_space = gymnasium.spaces.Box(-50.0, 50.0, shape=(2,), dtype=np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)  # the network's tanh range

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.error, self.change = float(self.np_random.uniform(-10.0, 10.0)), 0.0
        return np.array([self.error, self.change]), {}

    def step(self, action):
        self.change = 0.8 * self.change + float(action[0]) - 0.05 * self.error  # heating, inertia, losses
        self.error += 0.5 * self.change
        return np.array([self.error, self.change]), -abs(self.error), False, False, {}


# no time limit of its own: 100 steps an episode; the output neuron is tanh, so [-1, 1] maps onto the action
result = eant_torch.evolve(Thermostat, max_fevals=BUDGET, seed=0, population=4, output_activation="tanh",
                           **{"task.max_episode_steps": 100, "task.episodes": 4})
print(f"mean return {result.fitness:.1f} (0: always at 21 degrees) after {result.fevals:,} evaluations")
print(result.genome.render())
