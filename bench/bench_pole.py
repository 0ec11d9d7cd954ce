"""Pole-balancing fitness speed: the compiled episode loop beside the Python one, in the same run.

``python -m bench.bench_pole`` (``python -m bench pole`` also rebuilds BENCHMARKS.md).
The controller is the finite-difference LQR network of ``tests/test_pole.py``
(3 linear hidden neurons, 3 recurrent jumpers, float32): it balances every
episode, so each evaluation runs all its steps (the worst case; failing
candidates end early and cost less). For both loops (``PoleTask(kernel=...)``):

* DPNV fitness, ``P = 64`` candidates (the LQR weights with 1e-4 noise) x 1000
  steps: fitness evaluations per second;
* the same with 64 random weight vectors (most fall within a few dozen steps);
* the generalisation test: 625 starts x 1000 steps;
* the full solve check, ``is_solved`` on a fresh task: 1000 steps from the
  start, the generalisation test, then 100,000 steps.

Wall and CPU (``time.process_time``) seconds, best of 3 (the Python solve
check: once), one torch thread, one process on one core; the load average
before and after is recorded. The operation count per step is the
compiled loop's arithmetic, counted from its source (:func:`operations_per_step`).
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from bench.common import load_average, markdown_table, write_result
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.linear import Genome
from eant_torch.tasks.pole import PoleTask

P = 64
# Discrete-time LQR gains (force = -K @ state) of tests/test_pole.py.
LQR_K = np.array([2.50334105, 6.34889207, 139.43816057, 36.05306963, -83.68345009, -7.02556941])
#: One core's double-precision peak, flops per cycle: 2 FMA pipes x 4 lanes x 2 (AVX2); scalar code: 2 x 2.
VECTOR_FLOPS_PER_CYCLE, SCALAR_FLOPS_PER_CYCLE = 16, 4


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


def operations_per_step(net_macs: int) -> dict[str, int]:
    """Floating-point operations of one DPNV action in the compiled loop (two poles, RK4, 2 substeps).

    ``_derivs``: per pole 16 (g sin, q w, the force term, the mass term), then
    5 for the cart's acceleration and 5 per pole's, so 47, and 2 sin + 2 cos.
    One RK4 step: 4 derivatives, 3 x 6 stage states (x + h k: 2 each) and 6
    updates ``x + h/6 (a + 2b + 2c + d)`` (7 each): 266. An action is 2 RK4
    steps; the network's multiply-adds count 2, plus the input scaling, the
    output weight, the force (2 and a tanh), the failure test and the jiggle.
    """
    rk4 = 4 * 47 + 3 * 6 * 2 + 6 * 7
    flops = 2 * rk4 + 2 * net_macs + 3 + 1 + 2 + 3 + 3
    return {"flops": flops, "libm_calls": 2 * 4 * 4 + 1}


def libm_floor_ns(steps: int = 2_000_000) -> float:
    """Nanoseconds of one step's elementary functions alone: 16 sin, 16 cos and 1 tanh, as the loop calls them.

    The compiled loop keeps libm's bits (the reference's), so these 33 calls
    bound its speed from below whatever else is made faster. The angles
    change from call to call (no call is hoisted), the results are summed.
    """
    import math

    import numba

    @numba.njit(cache=False)
    def calls(n: int) -> float:  # noqa: ANN202
        total, angle = 0.0, 0.05
        for _ in range(n):
            for _ in range(16):
                total += math.sin(angle) + math.cos(angle)
                angle = 0.999 * angle + 1e-4
            total += math.tanh(angle)
        return total

    calls(10)
    start = time.perf_counter()
    calls(steps)
    return 1e9 * (time.perf_counter() - start) / steps


def clock_hz() -> float:
    """The CPU's clock from /proc/cpuinfo (its first 'cpu MHz'), 0 where unknown."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) * 1e6
    except OSError:
        pass
    return 0.0


def best_of(fn: Callable[[], Any], repeats: int = 3) -> tuple[float, float, Any]:
    """Best wall and best CPU seconds of ``repeats`` calls, and the last value."""
    wall = cpu = float("inf")
    value = None
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        value = fn()
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return wall, cpu, value


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return f"load average: {load_average()}"


def main() -> None:
    torch.set_num_threads(1)
    load_before = uptime()
    genome = dpnv_controller(PoleTask(variant="double_pole_nv"))
    net = compile_genome(genome)
    base = torch.tensor(genome.weights, dtype=torch.float32)
    generator = torch.Generator().manual_seed(0)
    good = base + 1e-4 * torch.randn(P, len(genome), generator=generator)
    rand = torch.randn(P, len(genome), generator=generator)
    first = time.perf_counter()
    PoleTask(variant="double_pole_nv", kernel="compiled").evaluate(net, good[:1])  # numba: compile or load its cache
    first_call = time.perf_counter() - first
    layout = net.layout()
    macs = layout.n_neurons * layout.n_inputs + layout.rec_rows * len(layout.state_columns) + int(
        sum(m * k for m, k in layout.levels[:, [1, 7]]))
    ops = operations_per_step(macs)
    rows: list[dict[str, Any]] = []
    for kernel in ("compiled", "python"):
        task = PoleTask(variant="double_pole_nv", kernel=kernel)
        wall, cpu, _ = best_of(lambda: task.evaluate(net, good))
        balanced = int(task.balanced_steps(net, good, max_steps=1000).min())
        rows.append({"what": f"DPNV fitness, P={P} balancing x 1000 steps", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": P / wall, "ns_per_step": 1e9 * wall / (P * 1000),
                     "note": f"all balance ({balanced} steps min)"})
        wall, cpu, _ = best_of(lambda: task.evaluate(net, rand))
        steps = task.balanced_steps(net, rand, max_steps=1000)
        rows.append({"what": f"DPNV fitness, P={P} random weights", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": P / wall, "ns_per_step": 1e9 * wall / int(steps.sum() + P),
                     "note": f"longest episode {int(steps.max())} steps"})
        wall, cpu, score = best_of(lambda: task.generalisation_score(net, base))
        rows.append({"what": "generalisation test, 625 starts x 1000 steps", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": None, "ns_per_step": None, "note": f"score {score}/625"})
        wall, cpu, solved = best_of(lambda: PoleTask(variant="double_pole_nv", kernel=kernel).is_solved(net, base),
                                    repeats=3 if kernel == "compiled" else 1)
        rows.append({"what": "full solve check (is_solved: 1000 steps, 625 starts, 100,000 steps)", "kernel": kernel,
                     "seconds": wall, "cpu_seconds": cpu, "fevals_per_s": None, "ns_per_step": None,
                     "note": f"solved: {solved}"})
    floor_ns = min(libm_floor_ns() for _ in range(3))
    load_after = uptime()
    compiled_ns = rows[0]["ns_per_step"]
    hz = clock_hz()
    gflops = ops["flops"] / compiled_ns
    share = {"vector": gflops * 1e9 / (VECTOR_FLOPS_PER_CYCLE * hz) if hz else None,
             "scalar": gflops * 1e9 / (SCALAR_FLOPS_PER_CYCLE * hz) if hz else None}
    for r in rows:
        same = next(o for o in rows if o["what"] == r["what"] and o["kernel"] == "python")
        r["speedup"] = same["seconds"] / r["seconds"] if r["kernel"] == "compiled" else None
    table = markdown_table(
        ["what", "kernel", "wall s", "CPU s", "fevals/s", "ns/step", "vs python", "note"],
        [(r["what"], r["kernel"], r["seconds"], r["cpu_seconds"],
          "" if r["fevals_per_s"] is None else round(r["fevals_per_s"]),
          "" if r["ns_per_step"] is None else round(r["ns_per_step"]),
          "" if r["speedup"] is None else f"{r['speedup']:.0f}x", r["note"]) for r in rows])
    notes = (f"Finite-difference LQR controller (3 hidden, 3 recurrent jumpers), float32, 1 torch thread, one "
             f"process; wall and CPU seconds best of 3 (the Python solve check: once). The compiled loop's first "
             f"call in this process took {first_call:.2f} s (numba: compiling, or loading its cache). One DPNV "
             f"action is {ops['flops']} floating-point operations and {ops['libm_calls']} libm calls (16 sin, 16 "
             f"cos, 1 tanh: RK4, 2 substeps, 2 poles), so {gflops:.2f} GFLOP/s at the balancing row's "
             f"{compiled_ns:.0f} ns per step"
             + (f": {100 * share['vector']:.1f} % of one core's AVX2 FMA peak ({VECTOR_FLOPS_PER_CYCLE} flops x "
                f"{hz / 1e9:.2f} GHz), {100 * share['scalar']:.0f} % of its scalar peak" if hz else "")
             + f". The 33 libm calls alone take {floor_ns:.0f} ns per step here (best of 3, numba, no other "
               f"work): {100 * floor_ns / compiled_ns:.0f} % of the compiled step, a ceiling of "
               f"{1e6 / floor_ns:,.0f} fevals/s for 1000-step episodes while the loop keeps libm's bits."
             + f" Load before: {load_before}; after: {load_after} (2 cores, shared).")
    write_result("pole", title="Pole balancing: DPNV fitness, generalisation test and solve check (compiled and "
                               "Python loops)",
                 command="OMP_NUM_THREADS=1 python -m bench.bench_pole", rows=rows, markdown=table,
                 notes=notes)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
