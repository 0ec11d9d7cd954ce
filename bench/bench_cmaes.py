"""CMA-ES exploitation speed: generations per second and where the time goes.

``python -m bench cmaes``. A 54-weight network (the minimal 10-input,
3-output structure plus two hidden tanh neurons) on the 3 DOF visual-servoing
training set (1023 tasks; the regression stand-in with the same shapes if
``ServoTask`` is not available), for 1 run, 3 lockstep runs (one batched
evaluation per generation) and 3 runs one after another. Then pycma's own
cost per generation (ask, tell, stop, no evaluation) for n = 33, 54, 200
weights. Every measurement runs in a fresh child process, once with numpy's
BLAS at its default thread count and once at 1 thread
(``OPENBLAS_NUM_THREADS=1``): on a small machine OpenBLAS's spinning worker
threads compete with torch's for the cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
import torch

from bench.common import ROOT, markdown_table, write_result
from eant_torch.exploitation import CMAES
from eant_torch.genome import Genome
from eant_torch.tasks.regression import RegressionTask

GENERATIONS = 200
REPEATS = 3


def genome_54(rng: np.random.Generator) -> Genome:
    """Minimal 10 -> 3 linear network (33 genes) plus hidden tanh neurons on outputs 0 and 1 (54 genes)."""
    genes: list[dict[str, Any]] = []
    hidden = {0: 10, 1: 9}  # output -> inputs of its hidden neuron
    for j in range(3):
        genes.append({"kind": "neuron", "id": j, "inputs": 10 + (j in hidden), "activation": "linear", "weight": 1.0})
        if j in hidden:
            genes.append({"kind": "neuron", "id": 3 + j, "inputs": hidden[j], "activation": "tanh", "weight": 0.1})
            genes += [{"kind": "input", "input": i, "weight": 0.1} for i in range(hidden[j])]
        genes += [{"kind": "input", "input": i, "weight": 0.0} for i in range(10)]
    genome = Genome.from_genes(genes, n_inputs=10, n_outputs=3)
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


def time_runs(genome: Genome, task: Any, n_runs: int, *, lockstep: bool) -> dict[str, float]:
    """Best-of-REPEATS wall time for GENERATIONS generations of ``n_runs`` runs, with its split."""
    cma = CMAES(runs=n_runs, max_generations=GENERATIONS, tol_std=0.0, window=GENERATIONS + 1)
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


def pycma_cost(n: int, generations: int = 300) -> dict[str, float]:
    """pycma's milliseconds per generation (ask, tell, stop) on a sphere, no network evaluation."""
    cma = CMAES()
    es = cma.strategy(np.zeros(n), np.random.default_rng(0))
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
    return out


def in_child(expression: str, *, one_thread: bool) -> Any:
    """Evaluate ``expression`` (JSON-able) in a fresh ``python`` whose BLAS uses 1 or the default threads."""
    env = {k: v for k, v in os.environ.items() if k not in _THREAD_VARS}
    if one_thread:
        env.update(dict.fromkeys(_THREAD_VARS, "1"))
    code = f"import json, bench.bench_cmaes as b; print(json.dumps({expression}))"
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"benchmark child failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


_THREAD_VARS = ("OPENBLAS_NUM_THREADS",)  # numpy's BLAS only; torch (MKL/OpenMP) keeps its pool
_CASES = (("1 run", 1, True), ("3 runs, lockstep", 3, True), ("3 runs, one after another", 3, False))


def speed_rows() -> list[dict[str, Any]]:
    """The lockstep speed cases in this process (run by :func:`main` in a child per BLAS setting)."""
    genome = genome_54(np.random.default_rng(0))
    task, task_name = servo_task()
    rows = []
    for label, n_runs, lockstep in _CASES:
        t = time_runs(genome, task, n_runs, lockstep=lockstep)
        run_gens = n_runs * GENERATIONS
        rows.append({"case": label, "task": task_name, "torch_threads": torch.get_num_threads(),
                     "n_weights": len(genome), "runs": n_runs,
                     "generations": GENERATIONS, "wall_s": t["wall_s"], "cpu_s": t["cpu_s"],
                     "run_generations_per_s": run_gens / t["wall_s"],
                     "pycma_share": t["cma_s"] / t["wall_s"], "eval_share": t["eval_s"] / t["wall_s"],
                     "eval_ms_per_run_generation": 1e3 * t["eval_s"] / run_gens,
                     "pycma_ms_per_run_generation": 1e3 * t["cma_s"] / run_gens})
    return rows


def main() -> None:
    rows, table, cost_table = [], [], []
    for threads, one in (("default", False), ("1", True)):
        for row in in_child("b.speed_rows()", one_thread=one):
            rows.append({**row, "blas_threads": threads})
            table.append([row["case"], threads, row["run_generations_per_s"], row["eval_ms_per_run_generation"],
                          row["pycma_ms_per_run_generation"], f"{100 * row['pycma_share']:.0f} %",
                          f"{100 * row['eval_share']:.0f} %"])
    for n in (33, 54, 200):
        for threads, one in (("default", False), ("1", True)):
            cost = in_child(f"b.pycma_cost({n})", one_thread=one)
            rows.append({"case": f"pycma only, n={n}", "blas_threads": threads, "n_weights": n, **cost})
            cost_table.append([n, cost["popsize"], threads, cost["ask"], cost["tell"], cost["stop"],
                               cost["ask"] + cost["tell"] + cost["stop"], cost["cpu"]])
    speed = markdown_table(["CMA-ES, 54 weights", "BLAS threads", "run-generations/s", "eval ms/run-gen",
                            "pycma ms/run-gen", "wall in pycma", "wall in evaluation"], table)
    overhead = markdown_table(["n", "popsize", "BLAS threads", "ask ms", "tell ms", "stop ms",
                               "total ms/gen", "CPU ms/gen"], cost_table)
    notes = (f"Task: {rows[0]['task']}. Best of {REPEATS} repeats of {GENERATIONS} generations, pycma's default "
             "population (15 for 54 weights), stop criteria off. 'pycma' is ask + tell + the stop checks, "
             "'evaluation' is task.evaluate on the batched weights, the rest is glue. Each setting runs in a "
             "fresh process: 'default' leaves numpy's OpenBLAS at its default thread count, '1' sets "
             "OPENBLAS_NUM_THREADS=1 (torch keeps its own thread pool). The second "
             "table is pycma alone on a sphere function (no network, no torch work in between).")
    write_result("cmaes", title="CMA-ES exploitation: generations per second", command="python -m bench cmaes",
                 rows=rows, markdown=speed + "\n\n" + overhead, notes=notes)


if __name__ == "__main__":
    main()
