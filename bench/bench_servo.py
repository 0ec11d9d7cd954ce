"""Visual-servoing fitness speed: fevals/s on 3 DOF and ms per 6 DOF evaluation.

``python -m bench servo``. ``task.evaluate(net, W)`` with ``P = 15`` weight
rows (one CMA-ES generation's worth): the network pass plus the batched
simulation of all tasks. 3 DOF: a 54-weight network (the minimal 10 -> 3
structure plus two hidden tanh neurons) on the 1023 training tasks; 6 DOF:
the minimal 16 -> 6 network (102 weights) on the 58,677 training tasks (the
paper needed about 1 s per 6 DOF evaluation on a 3 GHz CPU, section 4.1).
Each is timed with one torch thread (the recommended setting: parallelise
with worker processes), for the simulation's float64 (default) and float32,
with the fused kernel compiled by ``torch.compile`` (default) and, as the
baseline in the same run, the same kernel run eagerly (``compiled=False``:
plain torch ops in cache-sized chunks); "sim only" is ``fitness_of_motion``
on precomputed network outputs. Closed-loop rows: ``task.objective=closed_loop``
with K steps; subset rows: 6 DOF on a fresh random subsample of the training
moves at every call (``task.subset``), the subset's construction timed too. Wall time is best-of-5; "cpu ms/feval" is the
process CPU time of the same best repeat. A reference op (adding two
131,072-element float64 tensors) is timed with each row: larger values mean
the machine was busy.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from bench.common import genome_54, load_average, markdown_table, timeit, write_result
from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.servo import ServoTask, build_scene

P = 15
PAPER_6DOF_MS = 1000.0
TARGET_3DOF_FEVALS = 20_000
TARGET_6DOF_MS = 5.0


def timed(fn: Any, *, min_time: float) -> tuple[float, float]:
    """Best-of-5 (wall, cpu) seconds per call, each repeat running for about ``min_time``."""
    fn()
    start = time.perf_counter()
    fn()
    number = max(1, int(min_time / max(time.perf_counter() - start, 1e-7)))
    best = (float("inf"), float("inf"))
    for _ in range(5):
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        best = min(best, ((time.perf_counter() - wall) / number, (time.process_time() - cpu) / number))
    return best


def reference_us() -> float:
    a, b = torch.randn(131_072, dtype=torch.float64), torch.randn(131_072, dtype=torch.float64)
    return 1e6 * timeit(lambda: torch.add(a, b), min_time=0.05, repeats=5)


CLOSED_LOOP_STEPS = (5, 10)
SUBSET_6DOF = 5_000  # training moves per evaluation on a subsample (exploitation.subsample)


def measure(dof: int, dtype: torch.dtype, compiled: bool, steps: int = 0, subset: int = 0) -> dict[str, Any]:
    """One row; ``steps``: the closed-loop objective (``objective="closed_loop"``) with that many steps;
    ``subset``: evaluate on that many training tasks (``task.subset``, a fresh random draw per call, as a
    CMA-ES generation would), the subset's construction included in the time."""
    options = {"objective": "closed_loop", "steps": steps} if steps else {}
    full = ServoTask(dof=dof, split="train", dtype=dtype, compiled=compiled, **options)
    draw = torch.Generator().manual_seed(1)

    def make() -> ServoTask:
        return full.subset(torch.randperm(full.n_tasks, generator=draw)[:subset]) if subset else full

    task = make()
    genome = genome_54(input_weight=0.01) if dof == 3 else minimal(16, 6, weight=0.01)
    net = compile_genome(genome)
    generator = torch.Generator().manual_seed(0)
    weights = torch.tensor(genome.weights, dtype=torch.float32) + 0.02 * torch.randn(
        P, len(genome), generator=generator
    )
    outputs = net(task.inputs, weights=weights)
    start = time.perf_counter()
    task.evaluate(net, weights)  # compiled: traces and compiles (or loads from torch's on-disk cache)
    first_call_s = time.perf_counter() - start
    min_time = 0.3 if dof == 3 else 1.0
    total, cpu = timed(lambda: make().evaluate(net, weights), min_time=min_time)
    sim, _ = timed(lambda: task.fitness_of_motion(outputs), min_time=min_time)
    objective = f"closed loop K={steps}" if steps else "one step"
    objective += f", subset of {subset:,}" if subset else ""
    row = {"task": f"servo{dof}dof", "objective": objective,
           "tasks": task.n_tasks, "weights": len(genome), "P": P,
           "sim_dtype": str(dtype).removeprefix("torch."), "kernel": "compiled" if compiled else "eager",
           "fevals_per_s": P / total, "ms_per_feval": 1e3 * total / P, "cpu_ms_per_feval": 1e3 * cpu / P,
           "sim_ms_per_feval": 1e3 * sim / P, "first_call_s": first_call_s,
           "reference_us": reference_us()}
    print(f"  {row['task']} {row['objective']} {row['sim_dtype']} {row['kernel']}: {row['fevals_per_s']:.0f} fevals/s, "
          f"{row['ms_per_feval']:.3f} ms/feval (cpu {row['cpu_ms_per_feval']:.3f}, sim {row['sim_ms_per_feval']:.3f}), "
          f"reference op {row['reference_us']:.0f} us", flush=True)
    return row


def main() -> None:
    torch.set_num_threads(1)
    start = time.perf_counter()
    build_scene(6, "train", 0)
    generation_s = time.perf_counter() - start
    rows = [measure(dof, dtype, compiled) for dof in (3, 6) for dtype in (torch.float64, torch.float32)
            for compiled in (True, False)]
    rows += [measure(dof, torch.float64, True, steps) for dof in (3, 6) for steps in CLOSED_LOOP_STEPS]
    rows += [measure(6, dtype, True, subset=SUBSET_6DOF) for dtype in (torch.float64, torch.float32)]
    table = markdown_table(
        ["task", "objective", "tasks", "weights", "sim dtype", "kernel", "fevals/s", "ms/feval", "cpu ms/feval",
         "sim only ms/feval", "first call s", "reference op us"],
        [[r["task"], r["objective"], r["tasks"], r["weights"], r["sim_dtype"], r["kernel"], round(r["fevals_per_s"]),
          r["ms_per_feval"], r["cpu_ms_per_feval"], r["sim_ms_per_feval"], round(r["first_call_s"], 2),
          round(r["reference_us"])] for r in rows],
    )

    def best(task: str, key: str) -> float:
        return min(r[key] for r in rows if r["task"] == task and r["sim_dtype"] == "float64"
                   and r["kernel"] == "compiled" and r["objective"] == "one step")

    notes = (f"P = {P} weight rows per call, 1 torch thread. Targets: >= {TARGET_3DOF_FEVALS:,} fevals/s on 3 DOF "
             f"(compiled float64: "
             f"{1e3 / best('servo3dof', 'ms_per_feval'):,.0f} wall, {1e3 / best('servo3dof', 'cpu_ms_per_feval'):,.0f} "
             f"by CPU time), < {TARGET_6DOF_MS} ms per 6 DOF evaluation (best float64: "
             f"{best('servo6dof', 'ms_per_feval'):.2f} ms wall, {best('servo6dof', 'cpu_ms_per_feval'):.2f} ms CPU; "
             f"the paper: about {PAPER_6DOF_MS:.0f} ms). Generating the 6 DOF training set (58,677 tasks): "
             f"{generation_s:.2f} s. Load average at the end: {load_average(1)}.")
    write_result("servo", title="Visual-servoing fitness evaluation", command="python -m bench servo",
                 rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
