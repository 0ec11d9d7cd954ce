"""Pole-balancing fitness speed: DPNV fevals/s and the 625-start generalisation test.

``python -m bench pole``. The controller is the finite-difference LQR network
of ``tests/test_pole.py`` (3 linear hidden neurons, 3 recurrent jumpers,
float32): it balances every episode, so each evaluation runs all its steps
(the worst case; failing candidates end early and cost less).

* DPNV fitness, ``P = 20`` candidates (one CMA-ES batch's worth; the LQR
  weights with 1e-4 noise) x 1000 steps: fitness evaluations per second;
* the same with 20 random weight vectors (most fall within a few dozen steps);
* the generalisation test: 625 starts x 1000 steps in one batch;
* the start of ``is_solved``: 10,000 steps of one candidate (x 10 for the
  100,000-step check).

Times are best of 3, wall clock, one torch thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from bench.common import markdown_table, write_result
from eant_torch.genome.linear import Genome
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.pole import PoleTask

P = 20
# Discrete-time LQR gains (force = -K @ state) of tests/test_pole.py.
LQR_K = np.array([2.50334105, 6.34889207, 139.43816057, 36.05306963, -83.68345009, -7.02556941])


def dpnv_controller(task: PoleTask) -> Genome:
    """``y = a . x_t + b . x_{t-1}``: LQR with finite-difference velocities, one hidden neuron per input."""
    scales = np.array(task.variant.scales)
    gains = -LQR_K / 5.0
    pos, vel = gains[0::2] * scales, gains[1::2] * scales / 0.02
    a, b = pos + vel, -vel
    genes: list[dict[str, Any]] = [{"kind": "neuron", "id": 0, "inputs": 6, "weight": 1.0, "activation": "linear"}]
    for j, weight in enumerate(a):
        genes += [{"kind": "neuron", "id": j + 1, "inputs": 1, "weight": float(weight), "activation": "linear"},
                  {"kind": "input", "input": j, "weight": 1.0}]
    genes += [{"kind": "jumper_recurrent", "source": j + 1, "weight": float(w)} for j, w in enumerate(b)]
    return Genome.from_genes(genes, n_inputs=3, n_outputs=1)


def best_of(fn: Callable[[], Any], repeats: int = 3) -> tuple[float, Any]:
    best, value = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        best = min(best, time.perf_counter() - start)
    return best, value


def main() -> None:
    torch.set_num_threads(1)
    task = PoleTask(variant="double_pole_nv")
    genome = dpnv_controller(task)
    net = compile_genome(genome)
    base = torch.tensor(genome.weights, dtype=torch.float32)
    generator = torch.Generator().manual_seed(0)
    good = base + 1e-4 * torch.randn(P, len(genome), generator=generator)
    rand = torch.randn(P, len(genome), generator=generator)
    rows = []
    seconds, fitness = best_of(lambda: task.evaluate(net, good))
    balanced = int(task.balanced_steps(net, good, max_steps=1000).min())
    rows.append({"what": f"DPNV fitness, P={P} balancing x 1000 steps", "seconds": seconds,
                 "fevals_per_s": P / seconds, "note": f"all balance ({balanced} steps min)"})
    seconds, _ = best_of(lambda: task.evaluate(net, rand))
    steps = task.balanced_steps(net, rand, max_steps=1000)
    rows.append({"what": f"DPNV fitness, P={P} random weights", "seconds": seconds, "fevals_per_s": P / seconds,
                 "note": f"longest episode {int(steps.max())} steps"})
    seconds, score = best_of(lambda: task.generalisation_score(net, base))
    rows.append({"what": "generalisation test, 625 starts x 1000 steps", "seconds": seconds, "fevals_per_s": None,
                 "note": f"score {score}/625"})
    seconds, steps = best_of(lambda: task.balanced_steps(net, base[None], max_steps=10_000), repeats=1)
    rows.append({"what": "one candidate, 10,000 steps (is_solved: x 10)", "seconds": seconds, "fevals_per_s": None,
                 "note": f"{1e6 * seconds / 10_000:.0f} us per step"})
    table = markdown_table(["what", "seconds", "fevals/s", "note"],
                           [(r["what"], r["seconds"], "" if r["fevals_per_s"] is None else round(r["fevals_per_s"]),
                             r["note"]) for r in rows])
    write_result("pole", title="Pole balancing: DPNV fitness and generalisation test", command="python -m bench pole",
                 rows=rows, markdown=table,
                 notes="Finite-difference LQR controller (3 hidden, 3 recurrent jumpers), float32, 1 torch thread, "
                       "wall clock best of 3 on the shared 2-core machine.")


if __name__ == "__main__":
    main()
