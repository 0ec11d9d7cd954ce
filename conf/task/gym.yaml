# Any Gymnasium environment with a Box or Discrete action space (the `gym` extra):
# python train.py task=gym task.env_id=CartPole-v1
_target_: eant_torch.tasks.gym.GymTask
env_id: CartPole-v1
episodes: 5
max_episode_steps: null
seed: 0
