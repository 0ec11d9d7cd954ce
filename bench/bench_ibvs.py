"""The IBVS command as network inputs (``task.observation=ibvs``): its solve, and what it costs a closed loop.

``python -m bench.bench_ibvs`` (``python -m bench ibvs`` also rebuilds BENCHMARKS.md). The mean-matrix
command ``u = L^+ (y* - y)`` of ``P x s = 15 x 4,096`` seen 6 DOF images (one CMA-ES generation's
look on a 4,096-move sample, realistic conditions): the compiled normal-equation solve of
``ibvs_kernel.py`` against ``torch.linalg.lstsq`` of :meth:`ServoTask.mean_matrix` (the baselines'
path), in the same run; and the stepwise closed-loop fitness (K = 10, P = 15, float32) of the
IBVS start network with the command as inputs against the paper's inputs (the minimal network).
Wall time is the best of 5 repeats, one torch thread.
"""

from __future__ import annotations

import torch

from bench.bench_servo import timed
from bench.common import load_average, markdown_table, write_result
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.linear import minimal
from eant_torch.tasks.servo import ServoTask, ibvs_network

P, MOVES, STEPS = 15, 4096, 10
REAL6 = {"feature_noise": 1.0, "focal_error": 0.05, "gain_error": 0.03, "move_noise": 0.1, "turn_noise": 0.0005}


def solve_rows() -> list[dict]:
    full = ServoTask(dof=6, split="train", compiled=False, observation="ibvs", **REAL6)
    task = full.subset(torch.arange(MOVES))
    seen = task.sense(task.start_features).expand(P, MOVES, 8).contiguous()
    seen = seen + 0.01 * torch.randn(seen.shape, dtype=seen.dtype, generator=torch.Generator().manual_seed(0))
    desired = task.desired_features.to(torch.float64)

    def lstsq() -> torch.Tensor:
        return torch.linalg.lstsq(task.mean_matrix(seen), (desired - seen)[..., None]).solution[..., 0]

    torch.testing.assert_close(task.ibvs_command(seen), lstsq(), rtol=1e-7, atol=1e-9)
    rows = []
    for name, call in (("ibvs_kernel (normal equations, numba)", lambda: task.ibvs_command(seen)),
                       ("torch.linalg.lstsq of the mean matrix", lstsq)):
        wall, cpu = timed(call, min_time=1.0)
        rows.append({"what": name, "images": P * MOVES, "ms_per_call": 1e3 * wall, "us_per_image": 1e6 * wall / (P * MOVES),
                     "cpu_ms_per_call": 1e3 * cpu})
        print(f"  {name}: {1e3 * wall:.1f} ms for {P * MOVES:,} images", flush=True)
    return rows


def loop_rows() -> list[dict]:
    rows = []
    for observation in ("paper", "ibvs"):
        full = ServoTask(dof=6, split="train", dtype="float32", objective="closed_loop_success", steps=STEPS,
                         log_floor=0.005, observation=observation, **REAL6)
        task = full.subset(torch.arange(MOVES))
        genome = minimal(16, 6, weight=0.01) if observation == "paper" else ibvs_network(task, 0.5)
        net = compile_genome(genome)
        weights = (torch.tensor(genome.weights) + 0.01 * torch.randn(
            P, len(genome), dtype=torch.float64, generator=torch.Generator().manual_seed(0))).float()

        def call() -> torch.Tensor:
            with torch.inference_mode():
                return task.evaluate(net, weights)

        wall, cpu = timed(call, min_time=1.0)
        rows.append({"what": f"closed loop, observation={observation}", "weights": len(genome),
                     "fevals_per_s": P / wall, "ms_per_call": 1e3 * wall, "cpu_ms_per_call": 1e3 * cpu})
        print(f"  observation={observation}: {P / wall:.0f} fevals/s", flush=True)
    return rows


def main() -> None:
    torch.set_num_threads(1)
    solves, loops = solve_rows(), loop_rows()
    table = markdown_table(["what", "images", "ms per call", "us per image"],
                           [[r["what"], f"{r['images']:,}", round(r["ms_per_call"], 1), round(r["us_per_image"], 2)]
                            for r in solves])
    table += "\n\n" + markdown_table(["what", "weights", "fevals/s", "ms per call"],
                                     [[r["what"], r["weights"], round(r["fevals_per_s"]), round(r["ms_per_call"], 1)]
                                      for r in loops])
    notes = (f"6 DOF, realistic conditions, P = {P}, {MOVES:,} training moves, K = {STEPS} (stepwise loop, float32, "
             f"objective closed_loop_success); the solve {solves[1]['ms_per_call'] / solves[0]['ms_per_call']:.1f}x "
             f"faster than lstsq; the command costs the closed loop "
             f"{loops[0]['fevals_per_s'] / loops[1]['fevals_per_s']:.1f}x in evaluations per second. "
             f"Load average at the end: {load_average(2)}.")
    write_result("ibvs", title="The IBVS command as inputs: its solve and its cost in closed loop",
                 command="python -m bench.bench_ibvs", rows=[*solves, *loops], markdown=table, notes=notes)


if __name__ == "__main__":
    main()
