"""Evolve a controller for any Gymnasium environment (needs the ``gym`` extra).

:class:`GymTask` runs every candidate on ``episodes`` episodes, all
``P * episodes`` of them together: one batched network step (``net.step``,
recurrent state carried) per time step, then one ``step`` of each episode
still running; an episode that has ended (terminated or truncated) is not
stepped again, so a batch costs what its episodes' own steps cost. Fitness
is the mean undiscounted episode return.

The environment is a registered id (``env_id="CartPole-v1"``, made with
``gymnasium.make``) or, for an unregistered one, ``env=``: an instance
(each episode slot gets a ``copy.deepcopy`` of it), a factory (a callable
returning a fresh instance, e.g. the class). Every slot is its own environment,
reset with its episode's seed. Environments' own vectorised forms (e.g.
CartPole's ``vector_entry_point``) are not used: they reset every slot from
one random stream, so a candidate's start states would depend on the batch.

Observations: a ``Box`` observation is flattened to ``n_inputs`` values
(unscaled). Actions from the network's linear outputs ``y``:

* ``Discrete(n)``, ``n > 2``: ``n`` outputs, action ``start + argmax(y)``;
* ``Discrete(2)``: one output, action ``start + (y > 0)``;
* ``Box``: one output per action component, ``clip(y, -1, 1)`` mapped
  linearly onto ``[low, high]`` where both bounds are finite, else ``y``
  clipped to whichever bound is finite.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from torch import nn

from eant_torch.checks import check_finite, check_int
from eant_torch.tasks.base import BuiltFromArguments, checked_weights, network_dtype

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:  # pragma: no cover - exercised only without the extra
    gymnasium = None

#: Seed streams (SeedSequence spawn keys) for training episodes and for fresh check episodes.
_TRAIN, _CHECK = 0, 1
#: Fresh episodes a candidate must average ``solve_return`` over (Gymnasium's convention for CartPole).
SOLVE_EPISODES = 100


class GymTask(BuiltFromArguments):
    """A Gymnasium environment as a :class:`~eant_torch.tasks.base.Task` (fitness: mean return).

    ``episodes`` episodes per candidate, reset with the same ``episodes``
    seeds (drawn from ``seed``) at every :meth:`evaluate` call, so fitness is
    deterministic and candidates meet the same start states.
    ``max_episode_steps`` overrides the registered time limit; an environment
    with none needs it. ``solve_return`` (e.g. 475 for CartPole-v1, its
    registered ``reward_threshold``) turns on solve-and-count: a generation's best
    candidate whose training return reaches it is checked on 100 fresh
    episodes (:meth:`is_solved`), and the run stops once one passes.
    """

    def __init__(self, *, env_id: str | None = None, env: Any = None, episodes: int = 5,
                 max_episode_steps: int | None = None, solve_return: float | None = None, seed: int = 0):
        if gymnasium is None:
            raise ValueError("GymTask needs the gym extra: pip install 'eant-torch[gym]'")
        episodes = check_int("episodes", episodes, 1)
        max_episode_steps = check_int("max_episode_steps", max_episode_steps, 1, none_ok=True)
        if (env_id is None) == (env is None):
            raise ValueError("GymTask needs exactly one of env_id (a registered id) and env (an instance or factory)")
        self._factory = None if env is None else env_factory(env)
        if env_id is not None:
            try:
                spec = gymnasium.spec(env_id)
            except gymnasium.error.Error as error:
                raise ValueError(f"unknown env_id {env_id!r} ({error})") from None
            limited = spec.max_episode_steps is not None
        else:
            sample = self._factory()
            limited = has_time_limit(sample)
            sample.close()
        self.name = env_id or describe_env(env)
        if max_episode_steps is None and not limited:
            raise ValueError(f"env {self.name} has no time limit; pass max_episode_steps")
        self.env_id, self.episodes, self.max_episode_steps, self.seed = env_id, episodes, max_episode_steps, int(seed)
        #: Fitness at which the exploiters ask :meth:`is_solved` (None: never solved).
        self.solve_threshold = check_finite("solve_return", solve_return, none_ok=True)
        probe = self._make()
        try:
            self.observation_space, self.action_space = probe.observation_space, probe.action_space
        finally:
            probe.close()
        if not isinstance(self.observation_space, spaces.Box):
            raise ValueError(f"env {self.name}: only Box observations are supported, got {self.observation_space}")
        self.n_inputs = int(np.prod(self.observation_space.shape))
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            self.n_outputs = 1 if space.n == 2 else int(space.n)
        elif isinstance(space, spaces.Box):
            self.n_outputs = int(np.prod(space.shape))
        else:
            raise ValueError(f"env {self.name}: only Discrete or Box actions are supported, got {space}")
        self._envs: dict[int, list[Any]] = {}  # num_envs -> its environments (training and check sizes)

    # --------------------------------------------------------------- protocol
    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor:
        """Mean return ``[P]`` (float64) of each row of ``weights [P, L]`` over the training episodes."""
        weights = self._check(net, weights)
        return torch.from_numpy(self._returns(net, weights, self.episode_seeds(self.episodes)).mean(axis=1))

    def mean_return(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray, *, episodes: int = 100,
                    seed: int | None = None) -> float:
        """Mean return of one weight vector on ``episodes`` fresh episodes (not the training seeds)."""
        weights = torch.as_tensor(weights_1d)
        if weights.ndim != 1:
            raise ValueError(f"weights_1d must have shape [L], got {list(weights.shape)}")
        episodes = check_int("episodes", episodes, 1)
        weights = self._check(net, weights[None].to(network_dtype(net, weights)))
        seeds = self.episode_seeds(episodes, stream=_CHECK, seed=seed)
        return float(self._returns(net, weights, seeds).mean())

    def is_solved(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray) -> bool:
        """Mean return on 100 fresh episodes (:meth:`mean_return`) at least ``solve_return``."""
        if self.solve_threshold is None:
            return False
        return self.mean_return(net, weights_1d, episodes=SOLVE_EPISODES) >= self.solve_threshold

    def episode_seeds(self, episodes: int, *, stream: int = _TRAIN, seed: int | None = None) -> list[int]:
        """``episodes`` reset seeds from ``SeedSequence(seed or self.seed, spawn_key=(stream,))``."""
        sequence = np.random.SeedSequence(self.seed if seed is None else int(seed), spawn_key=(stream,))
        return [int(s) for s in sequence.generate_state(episodes)]

    def report(self, net: nn.Module, weights: torch.Tensor | np.ndarray) -> dict[str, Any]:
        """Mean return on the training episodes and on 100 fresh ones."""
        w = torch.as_tensor(weights)
        w = w.to(network_dtype(net, w))
        return {"env_id": self.name, "train_return": float(self.evaluate(net, w[None])[0]),
                "episodes": self.episodes, "fresh_return_100": self.mean_return(net, w, episodes=100)}

    def close(self) -> None:
        """Close the cached environments."""
        sizes, self._envs = self._envs, {}
        for envs in sizes.values():
            for env in envs:
                env.close()

    # -------------------------------------------------------------- internals
    def _make(self) -> Any:
        """One environment of the task (with its episode cap)."""
        if self._factory is not None:
            env = self._factory()
            return env if self.max_episode_steps is None else gymnasium.wrappers.TimeLimit(env, self.max_episode_steps)
        kwargs = {} if self.max_episode_steps is None else {"max_episode_steps": self.max_episode_steps}
        return gymnasium.make(self.env_id, **kwargs)

    def _slots(self, num_envs: int) -> list[Any]:
        """``num_envs`` environments, kept for the next batch of that size (at most two sizes alive)."""
        if num_envs not in self._envs:
            if len(self._envs) >= 2:
                for env in self._envs.pop(next(iter(self._envs))):
                    env.close()
            self._envs[num_envs] = [self._make() for _ in range(num_envs)]
        return self._envs[num_envs]

    def _returns(self, net: nn.Module, weights: torch.Tensor, seeds: list[int]) -> np.ndarray:
        """Returns ``[P, E]``: candidate ``p`` on episode seed ``seeds[e]`` is slot ``p * E + e``."""
        P, E = weights.shape[0], len(seeds)
        N = P * E
        envs = self._slots(N)
        observation = np.stack([np.asarray(env.reset(seed=seed)[0], dtype=np.float64).reshape(-1)
                                for env, seed in zip(envs, seeds * P)])
        returns = np.zeros(N)
        running = np.ones(N, dtype=bool)
        hidden = None
        with torch.no_grad():
            while running.any():
                x = torch.as_tensor(observation).to(weights.dtype)
                y, hidden = net.step(x.view(P, E, -1), hidden, weights=weights)
                action = self._actions(y.reshape(N, -1).to(torch.float64).numpy())
                for slot in np.flatnonzero(running):
                    seen, reward, terminated, truncated, _ = envs[slot].step(action[slot])
                    observation[slot] = np.asarray(seen, dtype=np.float64).reshape(-1)
                    returns[slot] += float(reward)
                    running[slot] = not (terminated or truncated)
        return returns.reshape(P, E)

    def _actions(self, y: np.ndarray) -> np.ndarray:
        """Network outputs ``[N, n_outputs]`` -> one action per episode slot."""
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            chosen = (y[:, 0] > 0).astype(np.int64) if space.n == 2 else np.argmax(y, axis=1)
            return (int(space.start) + chosen).astype(space.dtype)
        low, high = space.low.reshape(-1).astype(np.float64), space.high.reshape(-1).astype(np.float64)
        finite = np.isfinite(low) & np.isfinite(high)
        scaled = low + (np.clip(y, -1.0, 1.0) + 1.0) * 0.5 * np.where(finite, high - low, 0.0)
        action = np.where(finite, scaled, np.clip(y, low, high))
        return action.reshape(len(y), *space.shape).astype(space.dtype)

    def _check(self, net: nn.Module, weights: torch.Tensor | np.ndarray) -> torch.Tensor:
        return checked_weights(net, weights, n_inputs=self.n_inputs, n_outputs=self.n_outputs, task=self.name)

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass



def is_env(value: Any) -> bool:
    """Whether ``value`` is a Gymnasium environment instance (the gym extra installed)."""
    return gymnasium is not None and isinstance(value, gymnasium.Env)


def env_factory(env: Any) -> Any:
    """A function making fresh copies of ``env``: an instance (deep-copied), a class or a factory."""
    if is_env(env):
        def copy_of() -> Any:
            try:
                return copy.deepcopy(env)
            except Exception as error:  # noqa: BLE001 - any reason it cannot be copied
                raise ValueError(f"env {describe_env(env)} cannot be copied for the episode slots ({error}); "
                                 "pass a factory (a function returning a fresh environment) instead") from None
        copy_of()  # fail now, not in the first evaluation
        return copy_of
    if callable(env):
        def made() -> Any:
            instance = env()
            if not is_env(instance):
                raise ValueError(f"env factory {describe_env(env)} returned {type(instance).__name__}, "
                                 "not a gymnasium.Env")
            return instance
        return made
    raise ValueError(f"env must be a gymnasium.Env instance or a function returning one, got {env!r}")


def describe_env(env: Any) -> str:
    """A short name for an environment instance or factory (its class or function), for messages and records."""
    if is_env(env):
        spec = getattr(env, "spec", None)
        if spec is not None:
            return spec.id
        target = type(env.unwrapped)
    else:
        target = env
    return f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', type(target).__qualname__)}"


def has_time_limit(env: Any) -> bool:
    """Whether an environment instance ends its episodes after a fixed number of steps (a TimeLimit)."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps is not None:
        return True
    while isinstance(env, gymnasium.Wrapper):
        if isinstance(env, gymnasium.wrappers.TimeLimit):
            return True
        env = env.env
    return False
