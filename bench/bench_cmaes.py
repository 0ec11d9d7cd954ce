"""CMA-ES exploitation speed: generations per second and where the time goes.

``python -m bench cmaes``. A 54-weight network (the minimal 10-input,
3-output structure plus two hidden tanh neurons) on the 3 DOF visual-servoing
training set (1023 tasks; the regression stand-in with the same shapes if
``ServoTask`` is not available), for 1 run, 3 lockstep runs (one batched
evaluation per generation) and 3 runs one after another, on each backend
(pycma and the batched torch CMA-ES). Then pycma's own
cost per generation (ask, tell, stop, no evaluation) for n = 33, 54, 200
weights. Every measurement runs in a fresh child process, with numpy's BLAS
and torch at their default thread counts, with ``OPENBLAS_NUM_THREADS=1``,
and with both at one thread: on a small machine OpenBLAS's spinning worker
threads compete with torch's for the cores.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
import torch

from bench.common import ROOT, genome_54, markdown_table, write_result
from eant_torch.exploitation import CMAES
from eant_torch.exploitation.pycma_reference import pycma_strategy
from eant_torch.genome.linear import Genome
from eant_torch.tasks.regression import RegressionTask

GENERATIONS = 100
REPEATS = 2


def perturbed_genome_54(rng: np.random.Generator) -> Genome:
    """:func:`bench.common.genome_54` with input weights 0, every non-output weight perturbed by N(0, 0.05^2)."""
    genome = genome_54(input_weight=0.0)
    weights = genome.weights + 0.05 * rng.standard_normal(len(genome))
    weights[genome.output_genes()] = 1.0
    return genome.with_weights(weights)


def servo_task() -> tuple[Any, str]:
    """The 3 DOF training task, or the regression stand-in with its shapes."""
    try:
        from eant_torch.tasks.servo import ServoTask
    except ImportError:
        task = RegressionTask.tanh_target(n_samples=1023, n_inputs=10, n_outputs=3, seed=0)
        return task, "regression stand-in (1023 samples, 10 -> 3; ServoTask not available)"
    return ServoTask(dof=3, split="train", seed=0), "ServoTask(dof=3, split='train', seed=0), 1023 tasks"


def time_runs(genome: Genome, task: Any, n_runs: int, *, lockstep: bool, backend: str) -> dict[str, float]:
    """Best-of-REPEATS wall time for GENERATIONS generations of ``n_runs`` runs, with its split."""
    cma = CMAES(runs=n_runs, max_generations=GENERATIONS, tol_std=0.0, window=GENERATIONS + 1, backend=backend)
    seeds = np.random.SeedSequence(0).spawn(n_runs)
    best: dict[str, float] = {}
    for _ in range(REPEATS):
        start, cpu = time.perf_counter(), time.process_time()
        results = (cma.run_batch(genome, task, seeds) if lockstep
                   else [cma.run_batch(genome, task, [s])[0] for s in seeds])
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        if lockstep:
            cma_s, eval_s = results[0].stats["cma_seconds"], results[0].stats["eval_seconds"]
        else:
            cma_s = sum(r.stats["cma_seconds"] for r in results)
            eval_s = sum(r.stats["eval_seconds"] for r in results)
        if not best or wall < best["wall_s"]:
            best = {"wall_s": wall, "cpu_s": cpu, "cma_s": cma_s, "eval_s": eval_s}
    assert all(r.stats["generations"] == GENERATIONS for r in results)
    return best


def pycma_cost(n: int, generations: int = 300, gap_factor: float = 1.0) -> dict[str, float]:
    """pycma's milliseconds per generation (ask, tell, stop) on a sphere, no network evaluation.

    ``gap_factor`` multiplies pycma's lazy eigendecomposition gap (1: pycma's
    default, ``1 / (10 n (c1 + cmu))`` generations; larger changes the algorithm).
    """
    es = pycma_strategy(np.zeros(n), 0.5, np.random.default_rng(0))
    es.sm.lazy_update_gap *= gap_factor
    parts = {"ask": 0.0, "tell": 0.0, "stop": 0.0}
    cpu = time.process_time()
    for _ in range(generations):
        t0 = time.perf_counter()
        x = es.ask()
        t1 = time.perf_counter()
        es.tell(x, [float(v @ v) for v in x])
        t2 = time.perf_counter()
        es.stop()
        t3 = time.perf_counter()
        parts["ask"] += t1 - t0
        parts["tell"] += t2 - t1
        parts["stop"] += t3 - t2
    out = {k: 1e3 * v / generations for k, v in parts.items()}
    out["cpu"] = 1e3 * (time.process_time() - cpu) / generations
    out["popsize"] = int(es.popsize)
    out["eigendecompositions"] = int(es.sm.count_eigen)
    return out


def in_child(expression: str, *, blas_threads: int | None, torch_threads: int | None) -> Any:
    """Evaluate ``expression`` (JSON-able) in a fresh ``python`` with the given thread counts (None: default)."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = str(blas_threads)  # numpy's BLAS; torch uses MKL and its own pool
    setup = "" if torch_threads is None else f"import torch; torch.set_num_threads({torch_threads}); "
    code = f"{setup}import json, bench.bench_cmaes as b; print(json.dumps({expression}))"
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"benchmark child failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


_CASES = (("1 run", 1, True), ("3 runs, lockstep", 3, True), ("3 runs, one after another", 3, False))
# (numpy BLAS threads, torch threads); None: the library default (one per core)
_SETTINGS = ((None, None), (1, None), (1, 1))


def speed_rows() -> list[dict[str, Any]]:
    """The speed cases in this process (:func:`main` runs them in a child per thread setting)."""
    genome = perturbed_genome_54(np.random.default_rng(0))
    task, task_name = servo_task()
    rows = []
    for (label, n_runs, lockstep), backend in itertools.product(_CASES, ("pycma", "cholesky")):
        t = time_runs(genome, task, n_runs, lockstep=lockstep, backend=backend)
        run_gens = n_runs * GENERATIONS
        rows.append({"case": label, "backend": backend, "task": task_name, "torch_threads": torch.get_num_threads(),
                     "n_weights": len(genome), "runs": n_runs,
                     "generations": GENERATIONS, "wall_s": t["wall_s"], "cpu_s": t["cpu_s"],
                     "run_generations_per_s": run_gens / t["wall_s"],
                     "cma_share": t["cma_s"] / t["wall_s"], "eval_share": t["eval_s"] / t["wall_s"],
                     "eval_ms_per_run_generation": 1e3 * t["eval_s"] / run_gens,
                     "cma_ms_per_run_generation": 1e3 * t["cma_s"] / run_gens,
                     "cpu_ms_per_run_generation": 1e3 * t["cpu_s"] / run_gens})
    return rows


def _label(threads: int | None) -> str:
    return "default" if threads is None else str(threads)


def main() -> None:
    rows, table, cost_table = [], [], []
    for blas, threads in _SETTINGS:
        for row in in_child("b.speed_rows()", blas_threads=blas, torch_threads=threads):
            rows.append({**row, "blas_threads": _label(blas)})
            table.append([row["case"], row["backend"], _label(blas), row["torch_threads"], row["run_generations_per_s"],
                          row["eval_ms_per_run_generation"], row["cma_ms_per_run_generation"],
                          row["cpu_ms_per_run_generation"], f"{100 * row['cma_share']:.0f} %",
                          f"{100 * row['eval_share']:.0f} %"])
    for n in (33, 54, 200):
        for blas, gap in ((None, 1), (1, 1), (1, 10)):
            cost = in_child(f"b.pycma_cost({n}, gap_factor={gap})", blas_threads=blas, torch_threads=None)
            rows.append({"case": f"pycma only, n={n}", "blas_threads": _label(blas), "lazy_gap_factor": gap,
                         "n_weights": n, **cost})
            cost_table.append([n, cost["popsize"], _label(blas), gap, cost["eigendecompositions"], cost["ask"],
                               cost["tell"], cost["stop"], cost["ask"] + cost["tell"] + cost["stop"], cost["cpu"]])
    speed = markdown_table(["CMA-ES, 54 weights", "backend", "BLAS threads", "torch threads", "run-generations/s",
                            "eval ms/run-gen", "CMA-ES ms/run-gen", "CPU ms/run-gen", "wall in CMA-ES",
                            "wall in evaluation"], table)
    overhead = markdown_table(["n", "popsize", "BLAS threads", "eigen gap x", "eigendecompositions / 300 gens",
                               "ask ms", "tell ms", "stop ms", "total ms/gen", "CPU ms/gen"], cost_table)
    notes = (f"Task: {rows[0]['task']}. Best of {REPEATS} repeats of {GENERATIONS} generations, pycma's default "
             "population (15 for 54 weights), stop criteria off; a run-generation is one generation of one run. "
             "'CMA-ES' is the backend's ask + tell + stop checks (pycma: one optimiser per run; cholesky: all runs as one batched state), 'evaluation' is task.evaluate on the batched weights, "
             "the rest is glue. Each thread setting runs in a fresh process: 'BLAS threads' is numpy's "
             "OpenBLAS (OPENBLAS_NUM_THREADS), 'torch threads' torch's intra-op pool. Timings on a shared "
             "machine vary with its load; the one-thread settings vary least. The second table is pycma "
             "alone on a sphere function (no network, no torch work in between); 'eigen gap x10' stretches "
             "pycma's lazy eigendecomposition gap tenfold, for comparison only (it changes the algorithm, so "
             "the exploiter keeps pycma's default).")
    write_result("cmaes", title="CMA-ES exploitation: generations per second", command="python -m bench cmaes",
                 rows=rows, markdown=speed + "\n\n" + overhead, notes=notes)


if __name__ == "__main__":
    main()
