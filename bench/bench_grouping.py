"""What batching the CMA-ES runs of several same-sized jobs would buy (a measurement, not a feature).

``python -m bench grouping``. In a real ``cmaes_few`` generation most jobs
share their number of trainable weights with another job of the generation
(``docs/results/paper_settings``: 63-88 % of the jobs, 74-88 % of the
evaluations), so their runs could advance as one batched CMA-ES state. This
benchmark measures that on ``K`` jobs of one grown 3 DOF network's structure
(weights perturbed per job, as offspring of different parents of one
structure are), each with ``RUNS`` lockstep runs, for ``GENERATIONS``
generations (no stop criteria, so every variant does the same work):

* ``separate``: job after job, one ``BatchedCMA`` of ``RUNS`` runs each (what
  a worker does now);
* ``grouped``: one ``BatchedCMA`` of ``K x RUNS`` runs, each job's candidates
  evaluated by its own ``task.evaluate`` call;
* ``grouped, one kernel call``: the same, the jobs' network outputs
  concatenated into one call of the servo kernel.

All three give every run the same candidates and fitness values, bit for
bit (checked here): each run draws from its own generator, and the batched
update and kernel compute every run and row independently.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.bench_e2e import population  # noqa: E402
from bench.common import load_average, markdown_table, write_result  # noqa: E402
from eant_torch.exploitation import Fitness, trainable_genes  # noqa: E402
from eant_torch.exploitation.batched_cma import BatchedCMA  # noqa: E402
from eant_torch.genome.linear import Genome  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402

RUNS = 3
GENERATIONS = 300
GROUP_SIZES = (2, 4, 8)
ROUNDS = 3  # every variant this many times, round robin; the fastest round is reported


def jobs(genome: Genome, k: int) -> list[Genome]:
    """``k`` copies of ``genome`` with their weights perturbed (std 0.01), seeded by their index."""
    return [genome.replace(weights=genome.weights + 0.01 * np.random.default_rng(i).standard_normal(len(genome)))
            for i in range(k)]


def generators(job: int) -> list[np.random.Generator]:
    return [np.random.default_rng(seed) for seed in np.random.SeedSequence(job).spawn(RUNS)]


def separate(fitnesses: list[Fitness]) -> tuple[float, list[np.ndarray]]:
    values = []
    start = time.perf_counter()
    for job, fitness in enumerate(fitnesses):
        x0 = fitness.genome.weights[fitness.genes]
        cma = BatchedCMA(x0=x0, sigma0=0.5, rngs=generators(job), factor="cholesky")
        trail = []
        for _ in range(GENERATIONS):
            x = cma.ask()
            v = fitness(x.reshape(-1, x.shape[-1])).reshape(RUNS, -1)
            cma.tell(x, -v)
            cma.stds(), cma.numerical_stops()
            trail.append(v)
        values.append(np.stack(trail))
    return time.perf_counter() - start, values


def grouped(fitnesses: list[Fitness], task: ServoTask, *, one_kernel_call: bool) -> tuple[float, list[np.ndarray]]:
    k = len(fitnesses)
    start = time.perf_counter()
    x0 = np.concatenate([np.repeat(f.genome.weights[f.genes][None], RUNS, axis=0) for f in fitnesses])
    cma = BatchedCMA(x0=x0, sigma0=0.5, rngs=[g for job in range(k) for g in generators(job)], factor="cholesky")
    inputs = task.inputs_as(torch.float32)
    trail = []
    for _ in range(GENERATIONS):
        x = cma.ask()
        rows = x.reshape(k, -1, x.shape[-1])
        if one_kernel_call:
            with torch.inference_mode():
                outputs = [f.net(inputs, weights=f.weight_rows(r.numpy())) for f, r in zip(fitnesses, rows)]
                v = task.fitness_of_motion(torch.cat(outputs)).to(torch.float64).numpy()
        else:
            v = np.concatenate([f(r) for f, r in zip(fitnesses, rows)])
        v = v.reshape(k * RUNS, -1)
        cma.tell(x, -v)
        cma.stds(), cma.numerical_stops()
        trail.append(v)
    seconds = time.perf_counter() - start
    values = np.stack(trail).reshape(GENERATIONS, k, RUNS, -1)
    return seconds, [values[:, job] for job in range(k)]


def main() -> None:
    torch.set_num_threads(1)
    task = ServoTask(dof=3, split="train", seed=0)
    genome = max(population(), key=lambda g: len(trainable_genes(g, outputs=False)))
    n = len(trainable_genes(genome, outputs=False))
    variants = {"separate": separate,
                "grouped": lambda f: grouped(f, task, one_kernel_call=False),
                "grouped, one kernel call": lambda f: grouped(f, task, one_kernel_call=True)}
    rows: list[dict[str, Any]] = []
    for k in GROUP_SIZES:
        timings: dict[str, list[float]] = {name: [] for name in variants}
        results: dict[str, list[np.ndarray]] = {}
        for _ in range(ROUNDS):
            for name, run in variants.items():
                fitnesses = [Fitness(g, task, trainable_genes(g, outputs=False)) for g in jobs(genome, k)]
                fitnesses[0](fitnesses[0].genome.weights[fitnesses[0].genes][None])  # compiled before the clock
                seconds, results[name] = run(fitnesses)
                timings[name].append(seconds)
        reference = results["separate"]
        for name in variants:
            same = all(np.array_equal(a, b) for a, b in zip(results[name], reference))
            fastest = min(timings[name])
            fevals = k * GENERATIONS * reference[0].shape[1] * reference[0].shape[2]
            rows.append({"jobs": k, "variant": name, "n": n, "seconds": fastest, "fevals_per_s": fevals / fastest,
                         "ms_per_job_generation": 1e3 * fastest / (k * GENERATIONS), "same_values": same})
        base = rows[-len(variants)]["seconds"]  # separate
        for r in rows[-len(variants):]:
            r["speedup"] = base / r["seconds"]
            print(f"  {k} jobs, {r['variant']}: {r['fevals_per_s']:,.0f} fevals/s, {r['speedup']:.2f}x, "
                  f"same values: {r['same_values']}", flush=True)
    table = markdown_table(
        ["jobs of one size", "variant", "trainable weights", "fevals/s", "ms per job-generation", "vs separate",
         "same values"],
        [[r["jobs"], r["variant"], r["n"], round(r["fevals_per_s"]), r["ms_per_job_generation"],
          f"{r['speedup']:.2f}x", "yes" if r["same_values"] else "NO"] for r in rows])
    notes = (f"Serial, 1 torch thread, torch_cholesky state, {RUNS} runs per job, {GENERATIONS} generations "
             f"without stop criteria, the fastest of {ROUNDS} rounds per variant. Load average at the end: "
             f"{load_average()}.")
    write_result("grouping", title="What batching the CMA-ES runs of same-sized jobs would buy (not built)",
                 command="python -m bench grouping", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
