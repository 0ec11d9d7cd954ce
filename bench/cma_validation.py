"""Validation of the batched CMA-ES strategies (cholesky, eigen) against pycma on standard test functions.

``python -m bench.cma_validation [--seeds 15] [--dims 10 30 54]`` writes
``docs/results/cma_validation.md`` and ``.json``: for sphere, ellipsoid
(condition 1e6), Rosenbrock and Rastrigin, the evaluations each backend
needs to reach f < 1e-8 (median over the seeds that succeed) and the
success rate (Rastrigin also with population 20n at n = 10, where about half the runs succeed). Both backends start every seed from the same point
(uniform in [-3, 3]^n, sigma0 = 1) and draw their normals from the same
seeded generator; the default population; a run stops at the target, when
its largest coordinate standard deviation falls below 1e-9 (converged
elsewhere, for Rastrigin's local optima), at a numerical-safety stop, or
at ``2000 n`` generations. The servo part compares one exploitation of the
minimal 3 DOF network (``cmaes_few`` settings, capped) over 10 seeds.
"eigen" eigendecomposes C on pycma's schedule, "cholesky" (the default
backend) Cholesky-factors it every generation.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from bench.common import ROOT, machine_info, markdown_table
from eant_torch.exploitation.batched_cma import BatchedCMA
from eant_torch.exploitation.pycma_reference import pycma_strategy

TARGET = 1e-8
MIN_STD = 1e-9
OUT = ROOT / "docs" / "results" / "cma_validation"
OURS: dict[str, Callable[..., BatchedCMA]] = {  # backend -> its batched state
    "cholesky": lambda **kwargs: BatchedCMA(factorisation="cholesky", **kwargs),
    "eigen": lambda **kwargs: BatchedCMA(factorisation="eigen", **kwargs),
}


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


def run_pycma(f: Callable, n: int, seed: int, popsize: int | None = None) -> dict[str, Any]:
    x0, rng = start(n, seed)
    es = pycma_strategy(x0, 1.0, rng, popsize)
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


def run_batched(f: Callable, n: int, seeds: list[int], popsize: int | None = None,
              backend: str = "cholesky") -> list[dict[str, Any]]:
    starts = [start(n, s) for s in seeds]
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    active = list(range(len(seeds)))
    cma = OURS[backend](x0=np.stack([x0 for x0, _ in starts]), sigma0=1.0, rngs=[rng for _, rng in starts],
                        popsize=popsize)
    best = np.full(len(seeds), math.inf)
    for generation in range(1, 2000 * n + 1):
        x = cma.ask()
        values = f(x)
        cma.tell(values)
        best[active] = np.minimum(best[active], values.min(axis=1))
        stds = cma.stds().max(axis=1)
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
    cases = [(name, n, None) for n in dims for name in FUNCTIONS]
    cases += [("rastrigin", n, 20 * n) for n in dims if n <= 10]  # a population that succeeds about half the time
    rows = []
    for name, n, popsize in cases:
        f = FUNCTIONS[name]
        seeds = list(range(n_seeds))
        row: dict[str, Any] = {"function": name, "n": n, "popsize": popsize or "default"}
        for backend in ("pycma", *OURS):
            tic = time.perf_counter()
            runs = ([run_pycma(f, n, s, popsize) for s in seeds] if backend == "pycma"
                    else run_batched(f, n, seeds, popsize, backend))
            row[f"{backend}_seconds"] = time.perf_counter() - tic
            row[backend], row[f"{backend}_runs"] = summarise(runs), runs
        a = row["pycma"]["median_evaluations"]
        for backend in OURS:
            b = row[backend]["median_evaluations"]
            row[f"{backend}_ratio"] = b / a if a and b else None
        print(f"{name:>10} n={n:<3} popsize {row['popsize']}: " + "  ".join(
            f"{backend} {row[backend]['median_evaluations']} ({row[backend]['success_rate']:.0%}, "
            f"{row[f'{backend}_seconds']:.1f}s)" for backend in ("pycma", *OURS)), flush=True)
        rows.append(row)
    return rows


def permutation_p(a: np.ndarray, b: np.ndarray, draws: int = 20_000) -> float:
    """Two-sided permutation test of equal means (a fixed generator: the same p every time)."""
    rng = np.random.default_rng(0)
    pooled, observed = np.concatenate([a, b]), abs(a.mean() - b.mean())
    hits = sum(abs((p := rng.permutation(pooled))[: len(a)].mean() - p[len(a):].mean()) >= observed
               for _ in range(draws))
    return (hits + 1) / (draws + 1)


def servo_study(n_seeds: int, max_generations: int) -> list[dict[str, Any]]:
    """Best fitness after one exploitation (3 runs, cmaes_few criteria, capped) on 3 DOF, per backend.

    Two networks: the minimal one (linear: one optimum) and a grown one from an earlier run
    (51 weights, 2 hidden tanh neurons: several optima).
    """
    from eant_torch.exploitation import CMAES
    from eant_torch.genome.linear import Genome, minimal
    from eant_torch.tasks.servo import ServoTask

    task = ServoTask(dof=3, split="train", seed=0)
    networks = {"minimal (33 weights)": minimal(task.n_inputs, task.n_outputs),
                "grown (51 weights)": Genome.load(ROOT / "docs/results/study_3dof/cmaes_few_seed0/best.json")}
    rows = []
    for label, genome in networks.items():
        row: dict[str, Any] = {"network": label, "max_generations": max_generations}
        for backend in ("pycma", *OURS):
            cma = CMAES(backend=backend, window=5000, tol_improvement=1e-5, tol_std=5e-4,
                        max_generations=max_generations, runs=3)
            best, seconds = [], 0.0
            for seed in range(n_seeds):
                tic = time.perf_counter()
                results = cma.run_batch(genome, task, np.random.SeedSequence(seed).spawn(3))
                seconds += time.perf_counter() - tic
                best.append(max(r.fitness for r in results))
            row[backend] = {"best": best, "seconds": seconds}
            print(f"servo3dof {label} {backend}: {np.round(best, 6).tolist()} ({seconds:.1f}s)", flush=True)
        for backend in OURS:
            row[f"{backend}_p"] = permutation_p(np.array(row["pycma"]["best"]), np.array(row[backend]["best"]))
        rows.append(row)
    return rows


def write(rows: list[dict[str, Any]], servo: list[dict[str, Any]] | None, command: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "results.json").write_text(json.dumps(
        {"command": command, "machine": machine_info(), "functions": rows, "servo": servo}, indent=1) + "\n")
    table = []
    for row in rows:
        ratios = ["n/a" if row[f"{b}_ratio"] is None else f"{row[f'{b}_ratio']:.3f}" for b in OURS]
        table.append([row["function"], row["n"], row["popsize"],
                      *(row[b]["median_evaluations"] for b in ("pycma", *OURS)), *ratios,
                      *(f"{row[b]['success_rate']:.0%}" for b in ("pycma", *OURS))])
    machine = machine_info()
    text = ["# The batched CMA-ES against pycma", "", f"Command: `{command}`  ",
            f"Date: {machine['date']}; machine: {machine['cpu']}, {machine['cores']} cores, torch {machine['torch']}, "
            f"Python {machine['python']}, 1 torch thread. The seconds are each backend's wall time in one "
            "process and are comparable only within one run.", "",
            __doc__.split("\n\n", 1)[1].strip(), "",
            markdown_table(["function", "n", "popsize", *(f"{b} median evals" for b in ("pycma", *OURS)),
                            *(f"{b} / pycma" for b in OURS), *(f"{b} success" for b in ("pycma", *OURS))], table)]
    if servo:
        lines = []
        for row in servo:
            for backend in ("pycma", *OURS):
                v = np.array(row[backend]["best"])
                lines.append([row["network"], backend, f"{v.mean():.6f}", f"{v.std(ddof=1):.2e}", f"{v.min():.6f}",
                              f"{v.max():.6f}", f"{row[f'{backend}_p']:.2f}" if backend in OURS else "",
                              round(row[backend]["seconds"], 1)])
        text += ["", f"## servo3dof: best fitness after one exploitation ({len(servo[0]['cholesky']['best'])} seeds, "
                 f"3 runs, cmaes_few criteria, at most {servo[0]['max_generations']} generations)", "",
                 "p: two-sided permutation test of equal mean best fitness against pycma (20,000 permutations).", "",
                 markdown_table(["network", "backend", "mean", "std", "min", "max", "p", "seconds"], lines)]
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
