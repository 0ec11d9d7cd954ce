"""Inside a run against a tight loop: what each part of a CMA-ES generation costs where it runs.

``python -m bench inrun``. For each of ``bench e2e``'s 8 grown 3 DOF networks
and each backend of ``BACKENDS``, 3 lockstep runs advance ``GENERATIONS`` generations as in
``CMAES._advance`` (ask, weight rows, evaluation, tell and the stop
checks), each part timed on its own; every generation also evaluates the
same weight rows a second time, at once (the evaluation with its code and
data fresh in the caches). The baselines, in the same process: the
optimiser alone for as many generations (ask, tell, stop checks, no
evaluation in between), and ``task.evaluate`` in a tight loop on the last
generation's rows (``bench e2e``'s kernel figure). The ratio of a part
inside the run to its baseline is what the run pays for alternating a
fitness that streams megabytes through the caches with a Python optimiser.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402
from collections import defaultdict  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.bench_e2e import RUNS, population  # noqa: E402
from bench.common import load_average, markdown_table, timeit, write_result  # noqa: E402
from eant_torch.exploitation import CMAES, trainable_genes  # noqa: E402
from eant_torch.exploitation.base import Fitness  # noqa: E402
from eant_torch.exploitation.cma_backends import WORST, CMARuns  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402

GENERATIONS = 300
BACKENDS = ("torch_cholesky", "native")
PARTS = ("ask", "weight rows", "evaluation", "tell and stop checks")


def optimiser_step(strategy: CMARuns, values: np.ndarray) -> None:
    strategy.tell(np.where(np.isfinite(values), -values, WORST))
    strategy.stds(), strategy.sigma(), strategy.numerical_stops()


def in_run(fitness: Fitness, strategy: CMARuns, task: ServoTask, seconds: dict[str, float]) -> torch.Tensor:
    """``GENERATIONS`` generations, each part's seconds added to ``seconds``; the last weight rows."""
    clock = time.perf_counter
    for _ in range(GENERATIONS):
        t0 = clock()
        x = strategy.ask()
        t1 = clock()
        weights = fitness.weight_rows(x.reshape(-1, x.shape[-1]))
        t2 = clock()
        with torch.inference_mode():
            values = task.evaluate(fitness.net, weights)
            t3 = clock()
            task.evaluate(fitness.net, weights)
        t4 = clock()
        optimiser_step(strategy, values.numpy().reshape(x.shape[:2]))
        t5 = clock()
        for part, spent in zip((*PARTS, "evaluation, again at once"), (t1 - t0, t2 - t1, t3 - t2, t5 - t4, t4 - t3)):
            seconds[part] += spent
    return weights


def generators(index: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(index).spawn(RUNS)]


def main() -> None:
    torch.set_num_threads(1)
    task = ServoTask(dof=3, split="train", seed=0)
    genomes = population()
    rows = []
    for backend in BACKENDS:
        cma = CMAES(backend=backend)
        inside: dict[str, float] = defaultdict(float)
        alone: dict[str, float] = defaultdict(float)
        for index, genome in enumerate(genomes):
            fitness = Fitness(genome, task, trainable_genes(genome, outputs=False))
            x0 = genome.weights[fitness.genes]
            fitness(np.repeat(x0[None], 2, axis=0))  # the kernel compiled before the clock
            weights = in_run(fitness, cma.start(x0, generators(index)), task, inside)
            strategy = cma.start(x0, generators(index))
            values = np.random.default_rng(index).standard_normal((RUNS, strategy.popsize))
            start = time.perf_counter()
            for _ in range(GENERATIONS):
                strategy.ask()
                optimiser_step(strategy, values)
            alone["optimiser"] += time.perf_counter() - start
            with torch.inference_mode():
                alone["evaluation"] += GENERATIONS * timeit(lambda: task.evaluate(fitness.net, weights), min_time=0.2,
                                                            repeats=3)
        generations = GENERATIONS * len(genomes)
        per = {k: 1e6 * v / generations for k, v in inside.items()}
        base = {k: 1e6 * v / generations for k, v in alone.items()}
        parts = [
            ("optimiser (ask, tell, stop checks)", per["ask"] + per["tell and stop checks"], base["optimiser"]),
            ("evaluation", per["evaluation"], base["evaluation"]),
            ("evaluation, again at once", per["evaluation, again at once"], base["evaluation"]),
            ("weight rows", per["weight rows"], None),
        ]
        for part, in_run_us, tight_us in parts:
            r = {"backend": backend, "part": part, "in_run_us": in_run_us, "tight_loop_us": tight_us,
                 "ratio": None if tight_us is None else in_run_us / tight_us}
            print(f"  {backend} {part}: {in_run_us:.0f} us per generation in the run"
                  + ("" if tight_us is None else f", {tight_us:.0f} in a tight loop ({r['ratio']:.2f}x)"), flush=True)
            rows.append(r)
    table = markdown_table(["backend", "part of a generation", "in the run, us", "tight loop, us", "ratio"],
                           [[r["backend"], r["part"], round(r["in_run_us"]), "" if r["tight_loop_us"] is None
                             else round(r["tight_loop_us"]), "" if r["ratio"] is None else f"{r['ratio']:.2f}x"]
                            for r in rows])
    notes = (f"Backends {', '.join(BACKENDS)}, {RUNS} lockstep runs per network, {GENERATIONS} generations on each "
             f"of the {len(genomes)} networks of `bench e2e` (mean per generation over all of them); tight loops: "
             f"the optimiser alone for as many generations, `task.evaluate` best of 3 blocks of 0.2 s on the last "
             f"generation's rows; the kernel compiled before the clock. Load average at the end: {load_average()}.")
    write_result("inrun", title="Inside a run against a tight loop (3 DOF, one generation's parts)",
                 command="python -m bench inrun", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
