"""End to end: one cmaes_few exploitation of a fixed population, on each CMA-ES backend.

``python -m bench e2e``. The population is the 8 networks (36-67 weights)
that earlier real runs grew on 3 DOF (``docs/results/*_3dof/*/best.json``);
each is exploited as in a ``cmaes_few`` generation (3 lockstep CMA-ES runs,
the paper's "few fevals" stop criteria, capped at ``MAX_GENERATIONS``
generations so the benchmark takes minutes), serially, ``ROUNDS`` times per
backend in the same process, round robin, each backend's fastest round
reported (one round can be 30 % slower than the next on a shared machine).
Time is split into evaluation (``task.evaluate`` and the weight matrix it
is given), optimiser (ask, tell, stop checks) and the rest (glue).
"kernel fevals/s" is ``task.evaluate`` alone on the same networks with the
batch size the runs use (3 x popsize rows), timed at the start of every
round (best of 3 blocks of 0.2 s), each network's fastest time over the
rounds counting (6 DOF: timed before and after the runs, the faster
counting): a burst ceiling, which one slow moment of a shared machine
during a short kernel timing cannot lower. "of kernel, same window" (3
DOF) compares like with like in time: right after each network's
exploitation, ``task.evaluate`` is called back to back for as many
evaluations as that exploitation made (at 3 x popsize rows), and a
round's share is the kernel's seconds over the round's wall; the median
round is reported. On a machine whose speed drifts by 20 % from one
10-second window to the next, the burst figure is the fastest moment of
the kernel against a whole run, this one the kernel and the run in
adjacent windows.
The 6 DOF rows exploit the minimal
16 -> 6 network for ``GENERATIONS_6DOF`` generations on the full training
set, and (batched backends) for ``GENERATIONS_SUBSAMPLE`` generations with
candidates scored on ``SUBSAMPLE`` training moves (the servo6dof
experiment); there each generation also scores every run's best on the full
set (one feval each), and the kernel's figure is that mix.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.common import ROOT, load_average, markdown_table, timeit, write_result  # noqa: E402
from eant_torch.exploitation import CMAES, trainable_genes  # noqa: E402
from eant_torch.exploitation.batched_cma import CMAParameters  # noqa: E402
from eant_torch.genome.linear import Genome, minimal  # noqa: E402
from eant_torch.genome.compiler import compile_genome  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402

MAX_GENERATIONS = 1000
ROUNDS = 3  # 3 DOF: every backend this many times, round robin; the fastest round is reported
GENERATIONS_6DOF = 40
GENERATIONS_SUBSAMPLE = 300
SUBSAMPLE = 2048
RUNS = 3
BACKENDS = ("pycma", "eigen", "cholesky")
TORCH_BACKENDS = BACKENDS[1:]


def population() -> list[Genome]:
    paths = sorted(Path(ROOT, "docs", "results").glob("*_3dof/*/best.json"))
    return [Genome.load(p) for p in paths]


def popsize(genome: Genome) -> int:
    return CMAParameters.default(len(trainable_genes(genome, outputs=False))).popsize


def perturbed_rows(genome: Genome, rows: int) -> torch.Tensor:
    """``rows`` weight rows of ``genome`` (float32), each perturbed by N(0, 0.05^2) from a fixed seed."""
    return torch.tensor(genome.weights, dtype=torch.float32) + 0.05 * torch.randn(
        rows, len(genome), generator=torch.Generator().manual_seed(0))


def kernel_seconds_per_feval(task: ServoTask, genome: Genome, rows: int) -> float:
    """``task.evaluate`` alone, ``rows`` perturbed weight rows of ``genome``."""
    net, weights = compile_genome(genome), perturbed_rows(genome, rows)
    with torch.inference_mode():
        return timeit(lambda: task.evaluate(net, weights), min_time=0.2, repeats=3) / rows


def back_to_back_seconds(task: ServoTask, genome: Genome, rows: int, fevals: int) -> float:
    """``task.evaluate`` called back to back on ``rows`` perturbed weight rows of ``genome`` until it has
    made about ``fevals`` evaluations: the kernel alone for the evaluations of a run, in the run's window."""
    net, weights = compile_genome(genome), perturbed_rows(genome, rows)
    calls = max(1, round(fevals / rows))
    with torch.inference_mode():
        task.evaluate(net, weights)
        start = time.perf_counter()
        for _ in range(calls):
            task.evaluate(net, weights)
        return (time.perf_counter() - start) * fevals / (calls * rows)


def exploit(genomes: list[Genome], task: ServoTask, cma: CMAES, *, kernel_after: bool = False) -> dict[str, Any]:
    """Exploit every genome: wall, evaluation and optimiser seconds, and the evaluations per genome;
    ``kernel_after``: also ``window_kernel_s``, :func:`back_to_back_seconds` right after each exploitation."""
    wall = fevals = eval_s = cma_s = window_kernel = 0.0
    best, per_network = [], []
    for index, genome in enumerate(genomes):
        seeds = np.random.SeedSequence(index).spawn(RUNS)
        start = time.perf_counter()
        results = cma.run_batch(genome, task, seeds)
        wall += time.perf_counter() - start
        used = sum(r.fevals for r in results)
        if kernel_after:
            window_kernel += back_to_back_seconds(task, genome, RUNS * popsize(genome), used)
        fevals += used
        per_network.append(used)
        eval_s += results[0].stats["eval_seconds"]  # one Fitness per job: the same for every run
        cma_s += results[0].stats["cma_seconds"]
        best.append(max(r.fitness for r in results))
    return {"wall_s": wall, "fevals": fevals, "eval_s": eval_s, "cma_s": cma_s, "best": best,
            "fevals_per_network": per_network, "window_kernel_s": window_kernel if kernel_after else None}


def with_kernel(measured: dict[str, Any], seconds_per_feval: list[float]) -> dict[str, Any]:
    """``measured`` with ``kernel_s``: what its evaluations cost in the kernel alone (``seconds_per_feval[i]``
    for genome ``i``)."""
    kernel = sum(f * k for f, k in zip(measured["fevals_per_network"], seconds_per_feval))
    return {**measured, "kernel_s": kernel}


def window_shares(rounds: list[dict[str, Any]]) -> list[float]:
    """Each round's share of the kernel in its own window (kernel seconds over the round's wall)."""
    return [m["window_kernel_s"] / m["wall_s"] for m in rounds]


def row(label: str, backend: str, measured: dict[str, Any], window: list[float] | None = None) -> dict[str, Any]:
    """The table row of ``measured``; ``window``: the rounds' shares of the kernel in their own windows."""
    e2e = measured["fevals"] / measured["wall_s"]
    kernel = measured["fevals"] / measured["kernel_s"]
    out = {"case": label, "backend": backend, "fevals": int(measured["fevals"]), "wall_s": measured["wall_s"],
           "fevals_per_s": e2e, "kernel_fevals_per_s": kernel, "share_of_kernel": e2e / kernel,
           "eval_share": measured["eval_s"] / measured["wall_s"],
           "optimiser_share": measured["cma_s"] / measured["wall_s"],
           "glue_share": 1 - (measured["eval_s"] + measured["cma_s"]) / measured["wall_s"],
           "ms_per_feval": 1e3 * measured["wall_s"] / measured["fevals"],
           "kernel_ms_per_feval": 1e3 * measured["kernel_s"] / measured["fevals"], "best": measured["best"],
           "window_shares": window, "share_of_kernel_same_window": None if window is None else float(np.median(window))}
    same = "" if window is None else f", {100 * out['share_of_kernel_same_window']:.0f} % in its window (median round)"
    print(f"  {label} {backend}: {e2e:,.0f} fevals/s end to end ({100 * out['share_of_kernel']:.0f} % of the "
          f"kernel's {kernel:,.0f}{same}), eval {100 * out['eval_share']:.0f} %, optimiser "
          f"{100 * out['optimiser_share']:.0f} %, glue {100 * out['glue_share']:.0f} %", flush=True)
    return out


def main() -> None:
    torch.set_num_threads(1)
    rows = []
    task3 = ServoTask(dof=3, split="train", seed=0)
    genomes = population()
    cma_few = {"window": 5000, "tol_improvement": 1e-5, "tol_std": 5e-4, "max_generations": MAX_GENERATIONS}
    # each backend's fastest round against the kernel's fastest figure (the ceiling): the kernel alone
    # (at the batch size of each network's lockstep runs) is timed in every round, and each network's
    # fastest time over the rounds counts, so that a slow moment of a shared machine during one
    # short kernel timing cannot raise a backend's share
    rounds: dict[str, list[dict[str, Any]]] = {backend: [] for backend in BACKENDS}
    kernel3 = [float("inf")] * len(genomes)
    for _ in range(ROUNDS):
        kernel3 = [min(k, kernel_seconds_per_feval(task3, g, RUNS * popsize(g))) for k, g in zip(kernel3, genomes)]
        for backend in BACKENDS:
            rounds[backend].append(exploit(genomes, task3, CMAES(backend=backend, **cma_few), kernel_after=True))
    for backend, measured in rounds.items():
        fastest = min(measured, key=lambda m: m["wall_s"])
        rows.append(row(f"3 DOF, {len(genomes)} grown networks", backend, with_kernel(fastest, kernel3),
                        window_shares(measured)))
    task6 = ServoTask(dof=6, split="train", seed=0)
    genome6 = minimal(16, 6, weight=0.01)

    def full6() -> float:
        return kernel_seconds_per_feval(task6, genome6, RUNS * popsize(genome6))

    kernel6 = full6()
    measured6 = {backend: exploit([genome6], task6, CMAES(backend=backend, max_generations=GENERATIONS_6DOF,
                                                          tol_std=0.0)) for backend in BACKENDS}
    kernel6 = min(kernel6, full6())  # the faster of the timings before and after the runs
    for backend, m in measured6.items():
        rows.append(row("6 DOF, minimal network", backend, with_kernel(m, [kernel6])))
    pop6 = popsize(genome6)
    cases = np.sort(np.random.default_rng(0).choice(task6.n_tasks, size=SUBSAMPLE, replace=False))

    def mix() -> float:
        subset = kernel_seconds_per_feval(task6.subset(cases), genome6, pop6)
        full = kernel_seconds_per_feval(task6, genome6, RUNS)
        return (pop6 * subset + full) / (pop6 + 1)

    mixed = mix()
    measured_sub = {backend: exploit([genome6], task6, CMAES(backend=backend, max_generations=GENERATIONS_SUBSAMPLE,
                                                             tol_std=0.0, window=10**6, subsample=SUBSAMPLE))
                    for backend in TORCH_BACKENDS}
    mixed = min(mixed, mix())
    for backend, m in measured_sub.items():
        rows.append(row(f"6 DOF, minimal network, subsample {SUBSAMPLE}", backend, with_kernel(m, [mixed])))
    pycma = {r["case"]: r["fevals_per_s"] for r in rows if r["backend"] == "pycma"}
    for r in rows:
        r["speedup_vs_pycma"] = r["fevals_per_s"] / pycma[r["case"]] if r["case"] in pycma else None
    table = markdown_table(
        ["case", "backend", "fevals", "wall s", "fevals/s", "kernel fevals/s", "of kernel", "of kernel, same window",
         "evaluation",
         "optimiser", "glue", "ms/feval", "kernel ms/feval", "vs pycma"],
        [[r["case"], r["backend"], r["fevals"], r["wall_s"], round(r["fevals_per_s"]), round(r["kernel_fevals_per_s"]),
          f"{100 * r['share_of_kernel']:.0f} %",
          "" if r["share_of_kernel_same_window"] is None else f"{100 * r['share_of_kernel_same_window']:.0f} %",
          f"{100 * r['eval_share']:.0f} %",
          f"{100 * r['optimiser_share']:.0f} %", f"{100 * r['glue_share']:.0f} %", r["ms_per_feval"],
          r["kernel_ms_per_feval"],
          f"{r['speedup_vs_pycma']:.2f}x" if r["speedup_vs_pycma"] and r["backend"] != "pycma" else ""]
         for r in rows])
    notes = (f"Serial, 1 torch thread, {RUNS} lockstep runs per network, CMA-ES capped at {MAX_GENERATIONS} "
             f"generations (3 DOF: {ROUNDS} rounds over the backends, each backend's fastest kept) and "
             f"{GENERATIONS_6DOF} (6 DOF; {GENERATIONS_SUBSAMPLE} with a subsample of "
             f"{SUBSAMPLE} of {task6.n_tasks} moves, each generation's best per run also on all of them); the kernel was compiled before the clock "
             f"(first evaluation); the kernel's figure is its fastest timing (3 DOF: over the rounds; 6 DOF: before or "
             f"after the runs); \"same window\" (3 DOF): the kernel called back to back right after each "
             f"network's exploitation for as many evaluations, its seconds over the round's wall, the median of the "
             f"{ROUNDS} rounds. Load average at the end: {load_average()}.")
    write_result("e2e", title="End to end: one cmaes_few exploitation per network, on each CMA-ES backend",
                 command="python -m bench e2e", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
