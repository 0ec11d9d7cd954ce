"""Closed-loop fitness speed: the fused loop (servo_loop.py) against the stepwise reference loop.

``python -m bench.bench_closed_loop`` (``python -m bench closed_loop`` also
rebuilds BENCHMARKS.md). ``task.evaluate(net, W)`` with ``P = 15`` weight rows
(one CMA-ES generation) of the minimal 16 -> 6 network (102 weights) under
realistic conditions (``conf/task/servo6dof_real.yaml``'s values), eq. (1)
averaged over K = 10 look-and-move steps, on a fresh random subsample of 4,096
training moves at every call (its construction timed too, as a generation
draws one); 3 DOF: the 54-weight network of ``bench servo`` on all 1,023
training moves (``servo3dof_real.yaml``'s values); float32 simulation and network (``bench/dtype_check.py``: the
ranking agrees with float64), one torch thread. Fused (``task.loop=fused``): the
numba loop of ``servo_loop.py``, all K steps of every candidate in one call;
reference: ``loop="stepwise"`` (the default), K network passes and K compiled
kernel steps. Both are compiled before the clock ('first call s': the fused
loop's machine code loaded from numba's cache, or compiled once per dtype
for every network structure; the reference kernel's torch.compile graph).
Wall time is the best of 5
repeats; 'cpu' is the process CPU time of that repeat (the machine is shared:
CPU time is what one core gives); three rounds alternate the two loops and
each keeps its best round. Target: 1,000 fevals/s.
"""

from __future__ import annotations

import time
from typing import Any

import torch

from bench.bench_servo import reference_us, timed
from bench.common import genome_54, load_average, markdown_table, write_result
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.linear import minimal
from eant_torch.tasks.servo import ServoTask

P = 15
STEPS = 10
SUBSET = 4096
TARGET = 1000
REAL6 = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.1, "turn_noise": 0.0005}


def setup(*, fused: bool, dof: int = 6, dtype: torch.dtype = torch.float32, subset: int = SUBSET
          ) -> tuple[Any, dict[str, Any]]:
    """The timed call (a fresh subsample, then the closed-loop fitness) and its row's fixed fields; compiles.

    6 DOF: the minimal network on a fresh subsample of ``subset`` moves; 3 DOF: the 54-weight network of
    ``bench servo`` on all 1,023 training moves (``subset=0``)."""
    conditions = REAL6 if dof == 6 else {k: v for k, v in REAL6.items() if k != "turn_noise"}
    full = ServoTask(dof=dof, split="train", dtype=dtype, objective="closed_loop", steps=STEPS, **conditions)
    draw = torch.Generator().manual_seed(1)
    genome = minimal(16, 6, weight=0.01) if dof == 6 else genome_54(input_weight=0.01)
    net = compile_genome(genome, dtype=dtype)
    weights = (torch.tensor(genome.weights, dtype=torch.float64) + 0.02 * torch.randn(
        P, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(0))).to(dtype)

    def call() -> torch.Tensor:
        task = full.subset(torch.randperm(full.n_tasks, generator=draw)[:subset]) if subset else full
        with torch.inference_mode():
            return task.closed_loop_fitness(net, weights, fused=fused)

    start = time.perf_counter()
    call()
    row = {"task": f"servo{dof}dof", "loop": "fused" if fused else "reference", "K": STEPS, "moves": subset or full.n_tasks, "P": P,
           "weights": len(genome), "dtype": str(dtype).removeprefix("torch."),
           "first_call_s": time.perf_counter() - start}
    return call, row


def measure(call: Any, row: dict[str, Any]) -> dict[str, Any]:
    wall, cpu = timed(call, min_time=1.0)
    row = {**row, "fevals_per_s": P / wall, "fevals_per_cpu_s": P / cpu, "ms_per_call": 1e3 * wall,
           "cpu_ms_per_call": 1e3 * cpu, "reference_us": reference_us()}
    print(f"  {row['loop']}: {row['fevals_per_s']:.0f} fevals/s ({row['fevals_per_cpu_s']:.0f} by CPU time), "
          f"{row['ms_per_call']:.2f} ms per call, reference op {row['reference_us']:.0f} us", flush=True)
    return row


ROUNDS = 3


def main() -> None:
    torch.set_num_threads(1)
    calls = [setup(fused=True), setup(fused=False), setup(fused=True, dof=3, subset=0),
             setup(fused=False, dof=3, subset=0)]
    rounds = [[measure(call, row) for call, row in calls] for _ in range(ROUNDS)]  # alternating
    rows = [max((r[i] for r in rounds), key=lambda row: row["fevals_per_cpu_s"]) for i in range(len(calls))]
    for i, row in enumerate(rows):
        row["every_round_fevals_per_cpu_s"] = [round(r[i]["fevals_per_cpu_s"]) for r in rounds]
    fused, reference = rows[:2]
    table = markdown_table(
        ["task", "loop", "K", "moves", "P", "weights", "dtype", "fevals/s", "fevals/s by CPU time", "ms per call",
         "first call s", "reference op us"],
        [[r["task"], r["loop"], r["K"], r["moves"], r["P"], r["weights"], r["dtype"], round(r["fevals_per_s"]),
          round(r["fevals_per_cpu_s"]), round(r["ms_per_call"], 2), round(r["first_call_s"], 1),
          round(r["reference_us"])] for r in rows])
    notes = (f"Realistic conditions, eq. (1) averaged over K = {STEPS} steps, 6 DOF on a fresh subsample of "
             f"{SUBSET:,} training moves per call, 3 DOF on all 1,023, P = {P}, 1 torch thread; {ROUNDS} rounds alternating the "
             f"loops, each loop's round with the most fevals per CPU second kept (6 DOF by CPU time, every round: "
             f"fused {fused['every_round_fevals_per_cpu_s']}, reference {reference['every_round_fevals_per_cpu_s']}). "
             f"6 DOF fused {fused['fevals_per_s']:.0f} "
             f"fevals/s ({fused['fevals_per_cpu_s']:.0f} by CPU time), "
             f"{fused['fevals_per_s'] / reference['fevals_per_s']:.2f}x the reference loop; target {TARGET:,}. "
             f"Load average at the end: {load_average(2)}.")
    write_result("closed_loop", title="Closed-loop fitness (K = 10): fused loop against the stepwise reference",
                 command="python -m bench.bench_closed_loop", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
