"""The fused closed-loop fitness (servo_loop.py) against K explicit steps of the reference loop."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.linear import Genome, minimal
from eant_torch.tasks.servo import ServoTask
from eant_torch.tasks.servo_loop import LANES, NetworkPlan, plan_arrays

REAL3 = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.1}
REAL6 = {**REAL3, "turn_noise": 0.0005}


def grown(n_inputs: int, n_outputs: int) -> Genome:
    """The minimal network plus a hidden tanh neuron on output 0 (read by output 1 through a forward jumper),
    a hidden sigmoid neuron on output 2, and a recurrent jumper from output 1 into output 0."""
    hidden = n_outputs
    genes: list[dict[str, Any]] = []
    for j in range(n_outputs):
        extra = {0: 2, 1: 1, 2: 1}.get(j, 0)
        genes.append({"kind": "neuron", "id": j, "inputs": n_inputs + extra, "activation": "linear", "weight": 0.8})
        if j == 0:
            genes.append({"kind": "neuron", "id": hidden, "inputs": 5, "activation": "tanh", "weight": 0.3})
            genes += [{"kind": "input", "input": i, "weight": 0.2 - 0.05 * i} for i in range(5)]
            genes.append({"kind": "jumper_recurrent", "source": 1, "weight": 0.1})
        if j == 1:
            genes.append({"kind": "jumper_forward", "source": hidden, "weight": -0.4})
        if j == 2:
            genes.append({"kind": "neuron", "id": hidden + 1, "inputs": 3, "activation": "sigmoid", "weight": 0.2})
            genes += [{"kind": "input", "input": i, "weight": 0.3} for i in (1, 3, 5)]
        genes += [{"kind": "input", "input": i, "weight": 0.05 * ((i + j) % 3 - 1)} for i in range(n_inputs)]
    return Genome.from_genes(genes, n_inputs=n_inputs, n_outputs=n_outputs)


def explicit_steps(task: ServoTask, net: Any, weights: torch.Tensor, steps: int) -> torch.Tensor:
    """Eq. (1) after each of ``steps`` steps ``[K, P]``: per candidate, the camera geometry of ``task.step``."""
    rows = []
    for w in weights:
        points, features, state, per_step = task.marker_points, task.start_features, None, []
        for look in range(steps):
            inputs = task.observe(task.sense(features, look)).to(net.dtype)
            y, state = net.step(inputs, None if state is None else state, w[None])
            points, features, bad = task.step(y[0], points, look)
            per_step.append(-task.task_errors(features, bad).mean().sqrt())
        rows.append(torch.stack(per_step))
    return torch.stack(rows, dim=1)


@pytest.mark.parametrize("dof, conditions", [(3, REAL3), (6, REAL6), (6, {})])
def test_fused_loop_equals_explicit_steps_in_float64(dof: int, conditions: dict[str, float]) -> None:
    steps = 4
    n_in = 10 if dof == 3 else 16
    full = ServoTask(dof=dof, split="test", compiled=False, objective="closed_loop", steps=steps, **conditions)
    task = full.subset(torch.arange(0, full.n_tasks, 16))
    genome = grown(n_in, dof)
    net = compile_genome(genome, dtype=torch.float64)
    weights = torch.tensor(genome.weights, dtype=torch.float64) + 0.05 * torch.randn(
        3, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(dof))
    with torch.inference_mode():
        per_step = task._fused_fitness(net, weights)
        expected = explicit_steps(task, net, weights, steps)
        torch.testing.assert_close(per_step, expected, rtol=1e-12, atol=0.0)
        fused = task.closed_loop_fitness(net, weights, fused=True)
        reference = task.closed_loop_fitness(net, weights)  # the stepwise kernel loop (loop="stepwise")
    torch.testing.assert_close(fused, reference, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(fused, expected.mean(dim=0), rtol=1e-12, atol=0.0)


def explicit_errors(task: ServoTask, net: Any, w: torch.Tensor, steps: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per step, the per-task errors and badness of one candidate, stepped explicitly (``task.step``)."""
    points, features, state, per_step = task.marker_points, task.start_features, None, []
    for look in range(steps):
        inputs = task.observe(task.sense(features, look)).to(net.dtype)
        y, state = net.step(inputs, state, w[None])
        points, features, bad = task.step(y[0], points, look)
        per_step.append((task.task_errors(features, bad), bad))
    return per_step


def candidates(dof: int, conditions: dict[str, float], *, spread: float, **options: Any
               ) -> tuple[ServoTask, Any, torch.Tensor]:
    """Every 16th test task, the grown network in float64 and two weight rows around its weights."""
    full = ServoTask(dof=dof, split="test", compiled=False, **options, **conditions)
    task = full.subset(torch.arange(0, full.n_tasks, 16))
    genome = grown(task.n_inputs, dof)
    weights = torch.tensor(genome.weights, dtype=torch.float64) + spread * torch.randn(
        2, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(dof))
    return task, compile_genome(genome, dtype=torch.float64), weights


@pytest.mark.parametrize("loop", ["fused", "stepwise"])
@pytest.mark.parametrize("dof, conditions", [(3, REAL3), (6, REAL6)])
def test_the_task_log_objective_averages_each_tasks_log_error_over_explicit_steps(dof: int, conditions,
                                                                                  loop: str) -> None:
    steps, floor = 3, 0.5  # mm: a floor some tasks fall below within the steps, others not
    task, net, weights = candidates(dof, conditions, spread=0.05, objective="closed_loop_task_log", steps=steps,
                                    loop=loop, log_floor=floor)
    expected, below = torch.zeros(2, dtype=torch.float64), 0
    with torch.inference_mode():
        for p, w in enumerate(weights):
            for errors, _ in explicit_errors(task, net, w, steps):
                rms = errors.sqrt()
                below += int((rms < floor).sum())
                expected[p] += -rms.clamp_min(floor).log().mean() / steps
        torch.testing.assert_close(task.evaluate(net, weights), expected, rtol=1e-12, atol=0.0)
    assert 0 < below < 2 * steps * task.n_tasks


@pytest.mark.parametrize("dof, conditions", [(3, REAL3), (6, REAL6)])
def test_the_success_objective_scores_each_task_by_the_error_that_decides_it(dof: int, conditions) -> None:
    """Per task the final error, or the largest error of a step with badness where that is larger, on a log
    scale with the floor, averaged over the tasks (steps with badness are made likely by large weights)."""
    steps, floor = 3, 0.05
    task, net, weights = candidates(dof, conditions, spread=0.5, objective="closed_loop_success", steps=steps,
                                    log_floor=floor)
    expected, bad_steps = torch.zeros(2, dtype=torch.float64), 0
    with torch.inference_mode():
        for p, w in enumerate(weights):
            *earlier, (final, _) = explicit_errors(task, net, w, steps)
            deciding = torch.zeros(task.n_tasks, dtype=torch.float64)
            for errors, bad in earlier:
                bad_steps += int((bad > 0).sum())
                deciding = torch.where(bad > 0, torch.maximum(deciding, errors), deciding)
            expected[p] = -torch.maximum(final, deciding).sqrt().clamp_min(floor).log().mean()
        torch.testing.assert_close(task.evaluate(net, weights), expected, rtol=1e-12, atol=0.0)
    assert bad_steps > 0
    with pytest.raises(ValueError, match="stepwise loop only"):
        ServoTask(dof=dof, compiled=False, objective="closed_loop_success", loop="fused")


@pytest.mark.slow  # the float32 machine code: some seconds of numba compile on a fresh clone
@pytest.mark.parametrize("structure", ["minimal", "grown"])
def test_fused_loop_in_float32_is_close_to_float64(structure: str) -> None:
    """float32 simulation and network (the training setting) against float64 on 6 DOF under realistic conditions;
    the grown network's tanh and sigmoid neurons take the float32 loop's own tanh."""
    genome = minimal(16, 6, weight=0.01) if structure == "minimal" else grown(16, 6)
    weights = torch.tensor(genome.weights) + 0.02 * torch.randn(4, len(genome), dtype=torch.float64,
                                                                generator=torch.Generator().manual_seed(1))
    values = []
    for dtype in (torch.float64, torch.float32):
        full = ServoTask(dof=6, split="test", compiled=False, objective="closed_loop", steps=5, dtype=dtype,
                         loop="fused", **REAL6)
        net = compile_genome(genome, dtype=dtype)
        with torch.inference_mode():
            values.append(full.subset(torch.arange(0, full.n_tasks, 4)).evaluate(net, weights.to(dtype)))
    torch.testing.assert_close(values[1], values[0], rtol=1e-5, atol=0.0)
    assert bool((values[1].argsort() == values[0].argsort()).all())


def test_loop_option_is_checked() -> None:
    with pytest.raises(ValueError, match="task.loop must be one of"):
        ServoTask(dof=3, compiled=False, objective="closed_loop", loop="unrolled")


def test_the_plan_reads_every_gene_once() -> None:
    genome = grown(10, 3)
    net = compile_genome(genome)
    groups, terms, levels, kinds, outputs, state = plan_arrays(NetworkPlan.of(net))
    assert len(terms) + len(outputs) == len(genome)  # each gene's weight once (outputs' own weights included)
    assert sorted(terms[:, 0].tolist() + outputs[:, 1].tolist()) == sorted(set(net._slots.tolist()))
    assert kinds[1, 1] > kinds[1, 0] and len(state)  # the recurrent jumper
    assert levels[:, 5].sum() == 1 and levels[:, 3].sum() == 1  # the sigmoid and the tanh neuron
    assert NetworkPlan.cached(net) is NetworkPlan.cached(net)


@pytest.mark.parametrize("dof, split", [(3, "test"), (6, "hard")])
def test_fused_loop_equals_the_stepwise_loop_over_many_blocks_with_badness(dof: int, split: str) -> None:
    """More tasks than a block of lanes (the last block partial); on the hard split markers are lost and the
    camera comes close, so the exact badness runs in some lanes; a candidate with a NaN weight is not executed."""
    conditions = REAL3 if dof == 3 else REAL6
    full = ServoTask(dof=dof, split=split, compiled=False, objective="closed_loop", steps=3, **conditions)
    task = full.subset(torch.arange(0, 2 * LANES + 37))
    genome = grown(task.n_inputs, dof)
    net = compile_genome(genome, dtype=torch.float64)
    weights = torch.tensor(genome.weights, dtype=torch.float64) + 0.5 * torch.randn(
        3, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(7))
    weights[2, 0] = float("nan")
    with torch.inference_mode():
        fused = task.closed_loop_fitness(net, weights, fused=True)
        reference = task.closed_loop_fitness(net, weights)
        y, _ = net.step(task.observe(task.sense(task.start_features, 0)), None, weights[:1])
        _, _, bad = task.step(y[0], task.marker_points, 0)
    assert 0 < int((bad > 0).sum()) < task.n_tasks  # the first move is bad in some lanes, not in all
    torch.testing.assert_close(fused, reference, rtol=1e-12, atol=0.0)


def test_fused_loop_runs_a_float32_network_in_a_float64_simulation() -> None:
    """The training setting of a float64 task: float32 weight rows (the CMA-ES rows), the camera in float64; the
    fused loop runs the network in float64 too, the stepwise one in float32."""
    full = ServoTask(dof=6, split="test", compiled=False, objective="closed_loop", steps=4, **REAL6)
    task = full.subset(torch.arange(0, full.n_tasks, 3))
    genome = grown(task.n_inputs, 6)
    net = compile_genome(genome)
    weights = (torch.tensor(genome.weights, dtype=torch.float64) + 0.05 * torch.randn(
        4, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(3))).float()
    with torch.inference_mode():
        fused = task.closed_loop_fitness(net, weights, fused=True)
        reference = task.closed_loop_fitness(net, weights)
    torch.testing.assert_close(fused, reference, rtol=1e-6, atol=0.0)


def test_the_float32_loops_own_tanh_sine_and_cosine_are_accurate() -> None:
    numba = pytest.importorskip("numba")
    import numpy as np

    from eant_torch.tasks.servo_loop import _sin_cos32, _tanh32

    @numba.njit
    def each(x):  # noqa: ANN001, ANN202
        t, s, c = np.empty_like(x), np.empty_like(x), np.empty_like(x)
        for i in range(x.size):
            t[i] = _tanh32(x[i])
            s[i], c[i] = _sin_cos32(x[i])
        return t, s, c

    x = np.linspace(-2000.0, 2000.0, 400_001, dtype=np.float32)
    x = np.concatenate([x, np.linspace(-10.0, 10.0, 200_001, dtype=np.float32)])
    tanh, sine, cosine = (v.astype(np.float64) for v in each(x))
    wide = x.astype(np.float64)
    for got, want, ulps in ((tanh, np.tanh(wide), 7.0), (sine, np.sin(wide), 2.0), (cosine, np.cos(wide), 2.0)):
        small = np.abs(x) < 10.0
        ulp = np.spacing(np.abs(want).astype(np.float32)).astype(np.float64)
        assert float((np.abs(got - want) / ulp)[small].max()) <= ulps
        assert float(np.abs(got - want).max()) < 4e-7  # up to |x| = 2000 (the clamped command)
