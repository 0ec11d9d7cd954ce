"""Pole-balancing fitness speed: the compiled episode loop beside the Python one, in the same run.

``python -m bench.bench_pole`` (``python -m bench pole`` also rebuilds BENCHMARKS.md).
The controller is the finite-difference LQR network of ``tests/test_pole.py``
(3 linear hidden neurons, 3 recurrent jumpers, float32): it balances every
episode, so each evaluation runs all its steps (the worst case; failing
candidates end early and cost less). For both loops (``PoleTask(kernel=...)``):

* DPNV fitness, ``P = 64`` candidates (the LQR weights with 1e-4 noise) x 1000
  steps: fitness evaluations per second;
* the same for ``P = 13`` (CMA-ES's default population for 21 to 27 weights);
* the same with 64 random weight vectors (most fall within a few dozen steps);
* the generalisation test: 625 starts x 1000 steps;
* the full solve check, ``is_solved`` on a fresh task: 1000 steps from the
  start, the generalisation test, then 100,000 steps;
* the compiled balancing row again in 5 fresh processes: with the same code
  and inputs, a process ran it at 3,200 to 5,900 fevals/s on this machine.

Wall and CPU (``time.process_time``) seconds per call: the compiled loop's
short calls best of 5 rounds of about 0.5 s each, the rest best of 3 calls
(the Python solve check: once); one torch thread, one process pinned to one
CPU; the load average before and after is recorded. The operation count per step is the
compiled loop's arithmetic, counted from its source (:func:`operations_per_step`).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import load_average, markdown_table, write_result
from eant_torch.genome.compiler import CompiledNetwork, compile_genome
from eant_torch.genome.linear import Genome
from eant_torch.tasks.pole import PoleTask

P = 64
SMALL_P = 13  # CMA-ES's default population, 4 + 3 ln n, for 21 to 27 weights
# Discrete-time LQR gains (force = -K @ state) of tests/test_pole.py.
LQR_K = np.array([2.50334105, 6.34889207, 139.43816057, 36.05306963, -83.68345009, -7.02556941])
#: One core's double-precision peak, flops per cycle: 2 FMA pipes x 4 lanes x 2 (AVX2).
VECTOR_FLOPS_PER_CYCLE = 16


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


#: Floating-point operations of one cartpole_physics.sin_cos call, counted from its source: the
#: reduction 9, the powers of r^2 3, the sine polynomial 17, the cosine's 18, the quadrant 29.
SIN_COS_FLOPS = 76


def operations_per_step(net_macs: int) -> dict[str, int]:
    """Floating-point operations of one DPNV action in the compiled loop (two poles, RK4, 2 substeps).

    ``_derivs``: per pole 16 (g sin, q w, the force term, the mass term) and
    a :func:`sin_cos`, then 5 for the cart's acceleration and 5 per pole's.
    One RK4 step: 4 derivatives, 3 stage states (5 columns, 2 each, and 2 x 2
    for the angles' velocities of the last two) and 6 updates ``x + h/6 (a +
    2b + 2c + d)`` (7 each, and 3 x 2 for the position derivatives). An
    action is 2 RK4 steps; the network's multiply-adds count 2, plus the
    input scaling, the output weight, the force (2 and a tanh), the failure
    test and the jiggle.
    """
    derivs = 2 * (16 + SIN_COS_FLOPS) + 15
    rk4 = 4 * derivs + 3 * 10 + 2 * 4 + 6 * 7 + 3 * 6
    flops = 2 * rk4 + 2 * net_macs + 3 + 1 + 2 + 3 + 3
    return {"flops": flops, "library_calls": 1}


def clock_hz() -> float:
    """The CPU's clock from /proc/cpuinfo (its first 'cpu MHz'), 0 where unknown."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) * 1e6
    except OSError:
        pass
    return 0.0


def best_of(fn: Callable[[], Any], repeats: int = 3, *, min_time: float = 0.0) -> tuple[float, float, Any]:
    """Best wall and best CPU seconds per call of ``repeats`` rounds, and the last value.

    A round calls ``fn`` once, or with ``min_time`` as often as fills about
    that many seconds (short calls: the clock's and the CPU's warm-up).
    """
    number, value = 1, None
    if min_time:
        fn()  # warm-up
        start = time.perf_counter()
        value = fn()
        number = max(1, int(min_time / max(time.perf_counter() - start, 1e-7)))
    wall = cpu = float("inf")
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(number):
            value = fn()
        wall = min(wall, (time.perf_counter() - start) / number)
        cpu = min(cpu, (time.process_time() - start_cpu) / number)
    return wall, cpu, value


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return f"load average: {load_average()}"


PROCESSES = 5  # fresh processes timing the compiled P = 64 row: its speed varies from process to process here


def balancing_case() -> tuple[Genome, CompiledNetwork, torch.Tensor, torch.Generator]:
    """The LQR controller, its float32 network, the ``P`` balancing weight rows and the generator that drew them."""
    genome = dpnv_controller(PoleTask(variant="double_pole_nv"))
    generator = torch.Generator().manual_seed(0)
    good = torch.tensor(genome.weights, dtype=torch.float32) + 1e-4 * torch.randn(P, len(genome), generator=generator)
    return genome, compile_genome(genome), good, generator


def balancing_fevals_per_s() -> float:
    """The compiled loop's fevals/s on the balancing P = 64 row, in this process (best of 5 rounds of 0.5 s)."""
    torch.set_num_threads(1)
    _, net, good, _ = balancing_case()
    task = PoleTask(variant="double_pole_nv", kernel="compiled")
    wall, _, _ = best_of(lambda: task.evaluate(net, good), 5, min_time=0.5)
    return P / wall


def process_spread() -> list[float]:
    """:func:`balancing_fevals_per_s` in :data:`PROCESSES` fresh processes, one after the other."""
    code = "from bench.bench_pole import balancing_fevals_per_s as f; print(f())"
    return [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                 cwd=Path(__file__).resolve().parent.parent).stdout.split()[-1])
            for _ in range(PROCESSES)]


def main() -> None:
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):  # one core for the whole run: no migration mid-measurement
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    load_before = uptime()
    genome, net, good, generator = balancing_case()
    base = torch.tensor(genome.weights, dtype=torch.float32)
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

        def timed(fn: Callable[[], Any], compiled: bool = kernel == "compiled") -> tuple[float, float, Any]:
            return best_of(fn, 5, min_time=0.5) if compiled else best_of(fn)  # the compiled calls are short

        wall, cpu, _ = timed(lambda: task.evaluate(net, good))
        balanced = int(task.balanced_steps(net, good, max_steps=1000).min())
        rows.append({"what": f"DPNV fitness, P={P} balancing x 1000 steps", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": P / wall, "ns_per_step": 1e9 * wall / (P * 1000),
                     "note": f"all balance ({balanced} steps min)"})
        small = good[:SMALL_P]
        wall, cpu, _ = timed(lambda: task.evaluate(net, small))
        rows.append({"what": f"DPNV fitness, P={SMALL_P} balancing x 1000 steps", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": SMALL_P / wall, "ns_per_step": 1e9 * wall / (SMALL_P * 1000),
                     "note": "a CMA-ES population: fewer lanes filled"})
        wall, cpu, _ = timed(lambda: task.evaluate(net, rand))
        steps = task.balanced_steps(net, rand, max_steps=1000)
        rows.append({"what": f"DPNV fitness, P={P} random weights", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": P / wall, "ns_per_step": 1e9 * wall / int(steps.sum() + P),
                     "note": f"longest episode {int(steps.max())} steps"})
        wall, cpu, score = timed(lambda: task.generalisation_score(net, base))
        rows.append({"what": "generalisation test, 625 starts x 1000 steps", "kernel": kernel, "seconds": wall,
                     "cpu_seconds": cpu, "fevals_per_s": None, "ns_per_step": None, "note": f"score {score}/625"})
        wall, cpu, solved = best_of(lambda: PoleTask(variant="double_pole_nv", kernel=kernel).is_solved(net, base),
                                    repeats=3 if kernel == "compiled" else 1)
        rows.append({"what": "full solve check (is_solved: 1000 steps, 625 starts, 100,000 steps)", "kernel": kernel,
                     "seconds": wall, "cpu_seconds": cpu, "fevals_per_s": None, "ns_per_step": None,
                     "note": f"solved: {solved}"})
    spread = sorted(process_spread())
    load_after = uptime()
    compiled_ns = rows[0]["ns_per_step"]
    hz = clock_hz()
    gflops = ops["flops"] / compiled_ns
    share = gflops * 1e9 / (VECTOR_FLOPS_PER_CYCLE * hz) if hz else None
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
             f"process pinned to one CPU; wall and CPU seconds per call, the compiled loop's short calls best of 5 "
             f"rounds of 0.5 s, the rest best of 3 (the Python solve check: once). The compiled loop's first "
             f"call in this process took {first_call:.2f} s (numba: compiling, or loading its cache). One DPNV "
             f"action is {ops['flops']} floating-point operations (RK4, 2 substeps, 2 poles, 16 sin_cos) and "
             f"{ops['library_calls']} library call (the force's tanh), so {gflops:.2f} GFLOP/s at the balancing "
             f"row's {compiled_ns:.0f} ns per step"
             + (f": {100 * share:.0f} % of one core's AVX2 FMA peak ({VECTOR_FLOPS_PER_CYCLE} flops x "
                f"{hz / 1e9:.2f} GHz; the loop has no fused multiply-adds, so half that is its ceiling)"
                if hz else "")
             + f". The balancing P = {P} row in {PROCESSES} fresh processes: "
             + ", ".join(f"{v:,.0f}" for v in spread) + " fevals/s (median "
             + f"{spread[len(spread) // 2]:,.0f}; the same code and inputs: the speed of a process varies here)"
             + f". Load before: {load_before}; after: {load_after} (2 cores, shared).")
    rows[0]["process_spread"] = spread
    write_result("pole", title="Pole balancing: DPNV fitness, generalisation test and solve check (compiled and "
                               "Python loops)",
                 command="OMP_NUM_THREADS=1 python -m bench.bench_pole", rows=rows, markdown=table,
                 notes=notes)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
