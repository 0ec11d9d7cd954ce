defaults:
  - gym_schema
  - _self_
# Any Gymnasium environment with a Box or Discrete action space (the `gym` extra):
# python train.py task=gym task.env_id=CartPole-v1
env_id: CartPole-v1
episodes: 5
max_episode_steps: null
seed: 0
