"""CartPole-v1 from its Gymnasium id: the spaces set the network (4 inputs, 1 output: push right if > 0).

    python examples/cartpole.py        (EANT_EXAMPLE_BUDGET=N: N fitness evaluations)
"""

import os

import gymnasium
import torch

import eant_torch

BUDGET = int(os.environ.get("EANT_EXAMPLE_BUDGET", 5_000))
# experiment=gym: the run stops once a candidate's mean return over 100 fresh episodes reaches 475;
# every fitness evaluation is the mean return of 3 episodes, seeded from the run's seed
result = eant_torch.evolve("CartPole-v1", experiment="gym", max_fevals=BUDGET, seed=0, **{"task.episodes": 3})
print(f"training return {result.fitness:.0f} after {result.fevals:,} evaluations: {result.genome.render()}")

net, env = result.network(), gymnasium.make("CartPole-v1")
observation, _ = env.reset(seed=123)  # a fresh episode
total, done = 0.0, False
with torch.inference_mode():
    while not done:
        y = net(torch.as_tensor(observation, dtype=torch.float32)[None])[0, 0]
        observation, reward, terminated, truncated, _ = env.step(int(y > 0))
        total, done = total + reward, terminated or truncated
print(f"a fresh episode: return {total:.0f} (500 is the most)")
