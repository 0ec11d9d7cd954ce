"""Validation of the torch CMA-ES against pycma on standard test functions.

``python -m bench.cma_validation [--seeds 15] [--dims 10 30 54]`` writes
``docs/results/cma_validation.md`` and ``.json``: for sphere, ellipsoid
(condition 1e6), Rosenbrock and Rastrigin, the evaluations each backend
needs to reach f < 1e-8 (median over the seeds that succeed) and the
success rate. Both backends start every seed from the same point
(uniform in [-3, 3]^n, sigma0 = 1) and draw their normals from the same
seeded generator; the default population; a run stops at the target, when
its largest coordinate standard deviation falls below 1e-9 (converged
elsewhere, for Rastrigin's local optima), at a numerical-safety stop, or
at ``2000 n`` generations. The servo part compares one exploitation of the
minimal 3 DOF network (``cmaes_few`` settings, capped) over 10 seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import ROOT, machine_info, markdown_table
from eant_torch.exploitation.batched_cma import BatchedCMA
from eant_torch.exploitation.cma_backends import pycma_strategy

TARGET = 1e-8
MIN_STD = 1e-9
OUT = ROOT / "docs" / "results" / "cma_validation"


def sphere(x: np.ndarray) -> np.ndarray:
    return (x**2).sum(-1)


def ellipsoid(x: np.ndarray) -> np.ndarray:
    n = x.shape[-1]
    return (1e6 ** (np.arange(n) / (n - 1)) * x**2).sum(-1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    return (100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2).sum(-1)


def rastrigin(x: np.ndarray) -> np.ndarray:
    n = x.shape[-1]
    return 10 * n + (x**2 - 10 * np.cos(2 * np.pi * x)).sum(-1)


FUNCTIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "sphere": sphere, "ellipsoid": ellipsoid, "rosenbrock": rosenbrock, "rastrigin": rastrigin}


def start(n: int, seed: int) -> tuple[np.ndarray, np.random.Generator]:
    x0 = np.random.default_rng([seed, n, 1]).uniform(-3, 3, n)
    return x0, np.random.default_rng([seed, n, 2])


def run_pycma(f: Callable, n: int, seed: int) -> dict[str, Any]:
    x0, rng = start(n, seed)
    es = pycma_strategy(x0, 1.0, rng)
    best = math.inf
    for generation in range(1, 2000 * n + 1):
        x = es.ask()
        values = f(np.asarray(x))
        es.tell(x, values.tolist())
        best = min(best, float(values.min()))
        if best < TARGET:
            return {"success": True, "evaluations": int(es.countevals), "generations": generation}
        if float(np.max(es.stds)) < MIN_STD or es.stop():
            break
    return {"success": False, "evaluations": int(es.countevals), "generations": generation, "best": best}


def run_torch(f: Callable, n: int, seeds: list[int]) -> list[dict[str, Any]]:
    starts = [start(n, s) for s in seeds]
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    active = list(range(len(seeds)))
    cma = BatchedCMA(x0=np.stack([x0 for x0, _ in starts]), sigma0=1.0, rngs=[rng for _, rng in starts])
    best = np.full(len(seeds), math.inf)
    for generation in range(1, 2000 * n + 1):
        x = cma.ask()
        values = f(x.numpy())
        cma.tell(x, torch.from_numpy(values))
        best[active] = np.minimum(best[active], values.min(axis=1))
        stds = cma.stds().max(dim=1).values.numpy()
        numerical = cma.numerical_stops()
        keep = []
        for a, r in enumerate(active):
            if best[r] < TARGET:
                results[r] = {"success": True, "evaluations": generation * cma.params.popsize, "generations": generation}
            elif stds[a] < MIN_STD or numerical[a] or generation == 2000 * n:
                results[r] = {"success": False, "evaluations": generation * cma.params.popsize,
                              "generations": generation, "best": float(best[r])}
            keep.append(results[r] is None)
        if not all(keep):
            cma.keep(keep)
            active = [r for r, k in zip(active, keep) if k]
        if not active:
            break
    return results  # type: ignore[return-value]


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    hits = [r["evaluations"] for r in results if r["success"]]
    return {"success_rate": len(hits) / len(results), "median_evaluations": float(np.median(hits)) if hits else None,
            "runs": len(results)}


def functions_study(dims: list[int], n_seeds: int) -> list[dict[str, Any]]:
    rows = []
    for n in dims:
        for name, f in FUNCTIONS.items():
            seeds = list(range(n_seeds))
            tic = time.perf_counter()
            reference = [run_pycma(f, n, s) for s in seeds]
            pycma_s = time.perf_counter() - tic
            tic = time.perf_counter()
            ours = run_torch(f, n, seeds)
            torch_s = time.perf_counter() - tic
            row = {"function": name, "n": n, "pycma": summarise(reference), "torch": summarise(ours),
                   "pycma_seconds": pycma_s, "torch_seconds": torch_s,
                   "pycma_runs": reference, "torch_runs": ours}
            a, b = row["pycma"]["median_evaluations"], row["torch"]["median_evaluations"]
            row["ratio"] = b / a if a and b else None
            print(f"{name:>10} n={n:<3} pycma {a} ({row['pycma']['success_rate']:.0%}, {pycma_s:.1f}s)  "
                  f"torch {b} ({row['torch']['success_rate']:.0%}, {torch_s:.1f}s)", flush=True)
            rows.append(row)
    return rows


def servo_study(n_seeds: int, max_generations: int) -> dict[str, Any]:
    """Best fitness after one exploitation (3 runs, cmaes_few criteria, capped) of the minimal 3 DOF network."""
    from eant_torch.exploitation import CMAES
    from eant_torch.genome import minimal
    from eant_torch.tasks.servo import ServoTask

    task = ServoTask(dof=3, split="train", seed=0)
    genome = minimal(task.n_inputs, task.n_outputs)
    out: dict[str, Any] = {"max_generations": max_generations}
    for backend in ("pycma", "torch"):
        cma = CMAES(backend=backend, window=5000, tol_improvement=1e-5, tol_std=5e-4,
                    max_generations=max_generations, runs=3)
        best, seconds = [], 0.0
        for seed in range(n_seeds):
            tic = time.perf_counter()
            results = cma.run_batch(genome, task, np.random.SeedSequence(seed).spawn(3))
            seconds += time.perf_counter() - tic
            best.append(max(r.fitness for r in results))
        out[backend] = {"best": best, "seconds": seconds}
        print(f"servo3dof {backend}: {np.round(best, 6).tolist()} ({seconds:.1f}s)", flush=True)
    return out


def write(rows: list[dict[str, Any]], servo: dict[str, Any] | None, command: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "results.json").write_text(json.dumps(
        {"command": command, "machine": machine_info(), "functions": rows, "servo": servo}, indent=1) + "\n")
    table = []
    for row in rows:
        p, t = row["pycma"], row["torch"]
        table.append([row["function"], row["n"], p["median_evaluations"], t["median_evaluations"],
                      "n/a" if row["ratio"] is None else f"{row['ratio']:.3f}",
                      f"{p['success_rate']:.0%}", f"{t['success_rate']:.0%}"])
    text = ["# The torch CMA-ES against pycma", "", f"Command: `{command}`", "",
            __doc__.split("\n\n", 1)[1].strip(), "",
            markdown_table(["function", "n", "pycma median evals", "torch median evals", "torch / pycma",
                            "pycma success", "torch success"], table)]
    if servo:
        p, t = np.array(servo["pycma"]["best"]), np.array(servo["torch"]["best"])
        text += ["", f"## servo3dof, minimal network, one exploitation ({len(p)} seeds, 3 runs, "
                 f"cmaes_few criteria, at most {servo['max_generations']} generations)", "",
                 markdown_table(["backend", "mean best fitness", "std", "min", "max", "seconds"],
                                [["pycma", p.mean(), p.std(ddof=1), p.min(), p.max(), servo["pycma"]["seconds"]],
                                 ["torch", t.mean(), t.std(ddof=1), t.min(), t.max(), servo["torch"]["seconds"]]])]
    (OUT.with_suffix(".md")).write_text("\n".join(text) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=15)
    parser.add_argument("--dims", type=int, nargs="+", default=[10, 30, 54])
    parser.add_argument("--servo-seeds", type=int, default=10)
    parser.add_argument("--servo-generations", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    command = (f"python -m bench.cma_validation --seeds {args.seeds} --dims {' '.join(map(str, args.dims))} "
               f"--servo-seeds {args.servo_seeds} --servo-generations {args.servo_generations}")
    rows = functions_study(args.dims, args.seeds)
    write(rows, None, command)
    servo = servo_study(args.servo_seeds, args.servo_generations) if args.servo_seeds else None
    write(rows, servo, command)


if __name__ == "__main__":
    main()
