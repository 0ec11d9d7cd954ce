"""Gymnasium fitness speed: GymTask's evaluations per second against Gymnasium's own bare loop, same episodes.

``python -m bench.bench_gym`` (``python -m bench gym`` also rebuilds BENCHMARKS.md).
For CartPole-v1, Acrobot-v1 and Pendulum-v1: ``P = 20`` random linear
controllers (the minimal genome, weights N(0, 1)), ``episodes = 5`` each,
so 100 episodes per evaluation:

* ``GymTask(env_id, episodes=5).evaluate(net, W)``: whatever stepping
  ``eant_torch/tasks/gym.py`` does (the network batched over all episodes);
* the baseline, Gymnasium alone: the same 100 episodes (the same reset seeds,
  the same actions) one after another with ``gymnasium.make`` and
  ``env.step``, the linear policy ``y = x @ M`` in numpy (``M`` read off the
  network), no torch. Its returns must equal the task's; the row says so.

Wall and CPU seconds, best of 3, one torch thread, one process; env steps
are the baseline's (the episodes' lengths).
"""

from __future__ import annotations

import os
import subprocess
import time
from typing import Any

import numpy as np
import torch

from bench.common import markdown_table, write_result
from eant_torch.genome.compiler import CompiledNetwork, compile_genome
from eant_torch.genome.linear import minimal
from eant_torch.tasks.gym import GymTask

ENVS = ("CartPole-v1", "Acrobot-v1", "Pendulum-v1")
P, EPISODES = 20, 5


def linear_maps(net: CompiledNetwork, weights: torch.Tensor) -> np.ndarray:
    """``M [P, n_inputs, n_outputs]`` with ``y = x @ M[p]``: the minimal genome's network is linear."""
    eye = torch.eye(net.n_inputs, dtype=weights.dtype)
    with torch.no_grad():
        return net(eye, weights=weights).to(torch.float64).numpy()


def action_of(space: Any, y: np.ndarray) -> Any:
    """GymTask's action mapping (module docstring of eant_torch.tasks.gym) for one output vector ``y``."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        chosen = int(y[0] > 0) if space.n == 2 else int(np.argmax(y))
        return int(space.start) + chosen
    low, high = space.low.reshape(-1).astype(np.float64), space.high.reshape(-1).astype(np.float64)
    finite = np.isfinite(low) & np.isfinite(high)
    scaled = low + (np.clip(y, -1.0, 1.0) + 1.0) * 0.5 * np.where(finite, high - low, 0.0)
    out = np.where(finite, scaled, np.clip(y, low, high))
    return out.reshape(space.shape).astype(space.dtype)


def bare_loop(env_id: str, maps: np.ndarray, seeds: list[int]) -> tuple[np.ndarray, int]:
    """Returns ``[P, E]`` and env steps of the same episodes in plain ``env.step`` loops."""
    import gymnasium

    env = gymnasium.make(env_id)
    returns = np.zeros((len(maps), len(seeds)))
    steps = 0
    try:
        for p, m in enumerate(maps):
            for e, seed in enumerate(seeds):
                observation, _ = env.reset(seed=seed)
                done, total = False, 0.0
                while not done:
                    y = np.asarray(observation, dtype=np.float64).reshape(-1) @ m
                    observation, reward, terminated, truncated, _ = env.step(action_of(env.action_space, y))
                    total += float(reward)
                    steps += 1
                    done = terminated or truncated
                returns[p, e] = total
    finally:
        env.close()
    return returns, steps


def timed(fn: Any, repeats: int = 3) -> tuple[float, float, Any]:
    wall = cpu = float("inf")
    value = None
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        value = fn()
        wall, cpu = min(wall, time.perf_counter() - start), min(cpu, time.process_time() - start_cpu)
    return wall, cpu, value


def git_head(path: str) -> str:
    """The last commit that touched ``path`` (which GymTask was measured), and whether it has changed since."""
    try:
        head = subprocess.run(["git", "log", "-1", "--format=%h %cs", "--", path], capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", path], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{head} with uncommitted changes" if head and dirty else head


def main() -> None:
    torch.set_num_threads(1)
    load_before = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    rows: list[dict[str, Any]] = []
    for env_id in ENVS:
        task = GymTask(env_id=env_id, episodes=EPISODES)
        genome = minimal(task.n_inputs, task.n_outputs)
        net = compile_genome(genome, dtype=torch.float64)
        weights = torch.randn(P, len(genome), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        seeds = task.episode_seeds(EPISODES)
        wall, cpu, fitness = timed(lambda: task.evaluate(net, weights))
        maps = linear_maps(net, weights)
        base_wall, base_cpu, (returns, steps) = timed(lambda: bare_loop(env_id, maps, seeds))
        same = bool(np.allclose(returns.mean(axis=1), fitness.numpy(), rtol=1e-9, atol=1e-9))
        task.close()
        for what, w, c in (("GymTask.evaluate", wall, cpu), ("Gymnasium bare loop", base_wall, base_cpu)):
            rows.append({"env": env_id, "what": what, "seconds": w, "cpu_seconds": c, "fevals_per_s": P / w,
                         "env_steps": steps, "env_steps_per_s": steps / w, "vs_bare": base_wall / w,
                         "same_returns": same, "mean_return": float(returns.mean())})
    load_after = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    table = markdown_table(
        ["env", "what", "wall s", "CPU s", "fevals/s", "env steps", "env steps/s", "vs bare loop", "same returns"],
        [(r["env"], r["what"], r["seconds"], r["cpu_seconds"], round(r["fevals_per_s"], 1), r["env_steps"],
          round(r["env_steps_per_s"]), f"{r['vs_bare']:.2f}x", "yes" if r["same_returns"] else "NO") for r in rows])
    notes = (f"P = {P} random linear controllers (minimal genome, N(0, 1) weights, float64) x {EPISODES} episodes = "
             f"{P * EPISODES} episodes per evaluation; wall and CPU seconds best of 3, one torch thread, one process. "
             f"GymTask as in eant_torch/tasks/gym.py at {git_head('eant_torch/tasks/gym.py') or 'the working tree'}. "
             f"'vs bare loop': the bare loop's wall time over the row's. Load average before: {load_before}; "
             f"after: {load_after} (2 cores, shared).")
    write_result("gym", title="Gymnasium: GymTask fitness evaluations against Gymnasium's bare loop",
                 command="OMP_NUM_THREADS=1 python -m bench.bench_gym", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
