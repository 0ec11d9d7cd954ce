"""``eant_torch.evolve``: a FunctionTask to a stated accuracy within its budget, seeds, option errors,
Gymnasium ids and environments, Ctrl-C in the library, and nothing written without run_dir."""

from __future__ import annotations

import io
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import eant_torch
from eant_torch import ConfigError, FunctionTask, evolve

gymnasium = pytest.importorskip("gymnasium")

XS = torch.linspace(-3.0, 3.0, 64)[:, None]
SMALL = {"population": 4, "exploitation": {"max_generations": 200}, "progress": False}


def sine_rmse(net, weights):
    """Minus the RMSE of ``net`` against sin(x) on 64 points of [-3, 3], one value per weight row."""
    return -(net(XS, weights=weights)[..., 0] - torch.sin(XS[:, 0])).square().mean(dim=1).sqrt()


SINE = FunctionTask(sine_rmse, n_inputs=1, n_outputs=1)


def test_a_function_task_reaches_its_accuracy_within_the_budget(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = evolve(SINE, max_fevals=20_000, seed=0, **SMALL)
    assert result.fitness > -0.01  # RMSE below 0.01 (seed 0 reaches 0.0013, two hidden neurons)
    # The budget: every job of the last generation stops after the CMA-ES generation that reaches its
    # share, so the run ends at most one CMA-ES generation per run and job past it:
    # population (4 jobs) x runs (3) x popsize (4 + 3 ln n for n weights). Seed 0 spends 20,036.
    largest = max(record["weights"] for record in result.state.lineage)
    overshoot = 4 * 3 * (4 + int(3 * math.log(largest)))
    assert 20_000 <= result.fevals <= 20_000 + overshoot, (result.fevals, overshoot)
    assert result.history[-1]["fevals"] == result.fevals and result.run_dir is None
    net = result.network()
    with torch.inference_mode():
        assert (net(XS)[:, 0] - torch.sin(XS[:, 0])).abs().max() < 0.05
    assert list(tmp_path.iterdir()) == []  # no run_dir: nothing written


def test_the_same_seed_gives_the_same_champion() -> None:
    first, second, other = (evolve(SINE, max_fevals=2_000, seed=seed, **SMALL) for seed in (3, 3, 4))
    assert first.genome == second.genome and first.fitness == second.fitness
    assert stable(first.history) == stable(second.history)
    assert other.genome != first.genome


def stable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in ("wall_seconds", "fevals_per_second")} for row in rows]


@pytest.mark.parametrize("options, words", [
    ({"populaton": 4}, "populaton: unknown key"),
    ({"exploitation": {"sigma_0": 0.3}}, "exploitation.sigma_0: unknown key"),
    ({"exploitation.sigma_0": 0.3}, "exploitation.sigma_0: unknown key"),
    ({"experiment": "no_such_experiment"}, "no_such_experiment"),
    ({"population": "four"}, "population"),
])
def test_a_bad_option_is_one_line_naming_it(options: dict, words: str) -> None:
    with pytest.raises(ConfigError, match=words) as caught:
        evolve(SINE, **options)
    assert "\n" not in str(caught.value)


def test_a_plain_function_or_a_wrong_shape_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="wrap a fitness function in eant_torch.FunctionTask"):
        evolve(sine_rmse)
    with pytest.raises(ConfigError, match=r"returned shape \[2, 64\].*shape \[2\]"):
        evolve(FunctionTask(lambda net, w: net(XS, weights=w)[..., 0], n_inputs=1, n_outputs=1))
    with pytest.raises(ConfigError, match="task.episodes: the task is a FunctionTask object"):
        evolve(SINE, **{"task.episodes": 2})


def test_a_gymnasium_id_runs_end_to_end() -> None:
    result = evolve("CartPole-v1", max_fevals=60, seed=1, population=2, progress=False,
                    **{"task.episodes": 1, "task.max_episode_steps": 50})
    assert result.champion.genome.n_inputs == 4 and result.champion.genome.n_outputs == 1
    assert 0 < result.fitness <= 50 and result.fevals >= 60
    with torch.inference_mode():
        assert result.network()(torch.zeros(3, 4)).shape == (3, 1)


class Drift(gymnasium.Env):
    """A point on a line, pushed by a bounded force towards 0 (reward: minus its distance); random start."""

    observation_space = gymnasium.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float64)
    action_space = gymnasium.spaces.Box(-0.5, 0.5, shape=(1,), dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.v, self.t = float(self.np_random.uniform(-2, 2)), 0.0, 0
        return np.array([self.x, self.v]), {}

    def step(self, action):
        self.v = 0.9 * self.v + float(action[0])
        self.x += 0.1 * self.v
        self.t += 1
        return np.array([self.x, self.v]), -abs(self.x), abs(self.x) > 5, self.t >= 30, {}


def test_an_environment_steps_its_candidates_together_as_each_would_alone() -> None:
    from eant_torch.genome.linear import minimal
    from eant_torch.tasks.gym import GymTask

    with pytest.raises(ValueError, match="test_api.Drift has no time limit; pass max_episode_steps"):
        GymTask(env=Drift())
    task = GymTask(env=Drift(), episodes=3, seed=5, max_episode_steps=100)  # it ends its episodes itself at 30
    assert (task.n_inputs, task.n_outputs) == (2, 1)
    net = eant_torch.compile_genome(minimal(2, 1), dtype=torch.float64)
    weights = torch.tensor(np.random.default_rng(0).normal(size=(5, 3)) * 3)
    batched = task.evaluate(net, weights)
    env = Drift()
    for p in range(5):  # one candidate, one plain environment, episode after episode
        returns = []
        for seed in task.episode_seeds(3):
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                y = float(weights[p, 0] * (weights[p, 1:] @ torch.tensor(obs)))
                action = np.array([-0.5 + (min(max(y, -1.0), 1.0) + 1.0) * 0.5])  # [-1, 1] onto [-0.5, 0.5]
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            returns.append(total)
        assert float(batched[p]) == pytest.approx(np.mean(returns), rel=1e-12, abs=1e-12)
    torch.testing.assert_close(GymTask(env=Drift, episodes=3, seed=5, max_episode_steps=100).evaluate(net, weights), batched, rtol=0, atol=0)


def test_an_environment_instance_evolves_and_its_seed_is_the_runs() -> None:
    options = {"max_fevals": 300, "seed": 2, "population": 2, "progress": False, "task.max_episode_steps": 30}
    result, again = evolve(Drift(), **options), evolve(Drift, **options)
    assert result.genome == again.genome and result.fitness == again.fitness
    assert result.champion.genome.n_inputs == 2 and result.fitness > -60  # better than drifting at the start


def test_ctrl_c_in_evolve_names_the_saved_generation_and_run_dir_resumes(tmp_path: Path, capsys) -> None:
    run_dir = tmp_path / "run"
    interrupt = [True]

    def fitness(net, weights):  # Ctrl-C in the first evaluation after generation 0's checkpoint
        if interrupt[0] and (run_dir / "checkpoint.json").exists():
            raise KeyboardInterrupt
        return sine_rmse(net, weights)

    task = FunctionTask(fitness, n_inputs=1, n_outputs=1)
    options = {"max_fevals": 3_000, "seed": 0, "export": False, **SMALL}
    with pytest.raises(KeyboardInterrupt):
        evolve(task, run_dir=run_dir, **options)
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line == (f"interrupted: generation 0 is saved in {run_dir}; continue with: "
                    f"evolve(<the same task and options>, run_dir={str(run_dir)!r})")
    assert not (run_dir / ".lock").exists()
    interrupt[0] = False
    resumed = evolve(task, run_dir=run_dir, **options)
    reference = evolve(task, **options)
    assert resumed.genome == reference.genome and resumed.fevals == reference.fevals
    assert stable(resumed.history) == stable(reference.history)
    assert (run_dir / "best.json").exists() and not (run_dir / ".lock").exists()


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_counts_the_budget_and_progress_false_is_silent(monkeypatch) -> None:
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    evolve(SINE, max_fevals=1_500, seed=0, population=2, exploitation={"max_generations": 200})
    text = terminal.getvalue()
    assert re.search(r"run: +\d+%.*/1\.50?k", text), text[-500:]  # the run's bar: fevals of the budget, with ETA
    assert "exploiting slot 0" in text and "generation 0/11: best train" in text
    quiet = Terminal()
    monkeypatch.setattr(sys, "stderr", quiet)
    evolve(SINE, max_fevals=500, seed=0, population=2, progress=False)
    assert quiet.getvalue() == ""


def test_the_tools_read_the_task_from_a_run_directory(tmp_path: Path, capsys) -> None:
    import json

    from eant_torch.cli import evaluate

    run_dir = tmp_path / "run"
    options = {"task.episodes": 1, "task.max_episode_steps": 40}
    result = evolve("CartPole-v1", run_dir=run_dir, max_fevals=30, seed=1, population=2, export=False,
                    progress=False, **options)
    genome_file, name, task_options = evaluate.saved_run(run_dir)
    assert (genome_file, name) == (run_dir / "best.json", "gym")
    assert task_options == {"env_id": "CartPole-v1", "env": None, "episodes": 1, "max_episode_steps": 40,
                            "solve_return": None, "seed": 1}  # the run's seed seeds its episodes
    for path in (run_dir, run_dir / "best.json"):
        assert evaluate.main([str(path), "--json"]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["task"] == "gym" and report["fitness"] == result.fitness
    alone = tmp_path / "alone.json"
    result.genome.save(alone)
    assert evaluate.main([str(alone)]) == 2
    assert "--task is needed" in capsys.readouterr().err
