"""What slows a run's parts: the optimiser's calls and the evaluation, each timed right after other work.

``python -m bench interference``. ``bench inrun`` finds a CMA-ES generation
about 1.7x slower between two evaluations than in a loop of its own. Here
these calls are timed, each time right after one piece of other work:

* the batched Cholesky factorisation of ``torch_cholesky`` (``torch.linalg.cholesky_ex``
  of 3 covariances of a 50-weight network, what each ``ask`` does);
* one whole ``torch_cholesky`` generation (ask, tell, stop checks) of 3 runs
  at n = 50, on values that do not depend on the candidates, and one of ``native``;
* one evaluation of a grown 3 DOF network (``task.evaluate``, 3 x popsize
  rows, as in a run);

and the other work is nothing, 0.5 ms of pure Python, one evaluation, the
float32 GEMM of that evaluation's size alone (``torch.mm``, MKL), streaming
as many bytes as that GEMM writes (``add_``), and one ``native`` generation.
Conditions round robin, ``ROUNDS`` rounds, each condition's fastest round
mean reported. Then ``IN_A_ROW`` evaluations back to back after
``OPTIMISER_BEFORE`` native generations, each position timed: how many
calls the evaluation takes to reach its pace after the optimiser.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.bench_e2e import RUNS, perturbed_rows, population, popsize  # noqa: E402
from bench.common import load_average, markdown_table, write_result  # noqa: E402
from eant_torch.exploitation.cma_backends import NativeRuns, TorchCholeskyRuns  # noqa: E402
from eant_torch.genome.compiler import compile_genome  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402

N = 50  # weights of the optimiser's runs
ROUNDS = 3
CALLS = 300  # timed calls per condition and round
SPIN_S = 0.0005
IN_A_ROW, OPTIMISER_BEFORE, REPEATS = 12, 20, 60  # evaluations_in_a_row


def evaluation(task: ServoTask) -> Callable[[], object]:
    """One evaluation of the first of bench e2e's networks, at the batch size of its runs."""
    genome = population()[0]
    net, weights = compile_genome(genome), perturbed_rows(genome, RUNS * popsize(genome))

    def evaluate() -> object:
        with torch.inference_mode():
            return task.evaluate(net, weights)

    return evaluate


def generation(backend: type) -> Callable[[], None]:
    """One generation (ask, tell, stop checks) of 3 runs at n = ``N`` of the backend ``backend``."""
    runs = backend(x0=np.zeros(N), sigma0=0.5, rngs=[np.random.default_rng(s) for s in range(RUNS)])
    values = np.random.default_rng(0).standard_normal((RUNS, runs.popsize))

    def step() -> None:
        runs.ask()
        runs.tell(values)
        runs.stds(), runs.sigma(), runs.numerical_stops()

    return step


def conditions(task: ServoTask) -> dict[str, Callable[[], object]]:
    """The other work, by name."""
    genome = population()[0]
    net, rows = compile_genome(genome), RUNS * popsize(genome)
    a, b = torch.randn(rows * net.n_neurons, task.n_inputs), torch.randn(task.n_inputs, task.n_tasks)
    out = torch.empty(a.shape[0], b.shape[1])

    def spin() -> None:
        end = time.perf_counter() + SPIN_S
        while time.perf_counter() < end:
            pass

    return {"nothing": lambda: None, f"{1e3 * SPIN_S:.1f} ms of Python": spin,
            "one evaluation (task.evaluate)": evaluation(task),
            f"its GEMM alone (torch.mm {a.shape[0]}x{a.shape[1]} @ {b.shape[0]}x{b.shape[1]})": lambda: torch.mm(
                a, b, out=out),
            f"streaming {out.numel() * 4 / 1e6:.1f} MB (add_)": lambda: out.add_(1.0),
            "one native generation": generation(NativeRuns)}


def timed_calls(task: ServoTask) -> dict[str, Callable[[], object]]:
    """The calls timed, by name."""
    rng = np.random.default_rng(0)
    factors = rng.standard_normal((RUNS, N, N))
    covariances = torch.from_numpy(factors @ factors.transpose(0, 2, 1) / N + np.eye(N))
    return {f"Cholesky of {RUNS} covariances (n = {N})": lambda: torch.linalg.cholesky_ex(covariances),
            f"one torch_cholesky generation ({RUNS} runs, n = {N})": generation(TorchCholeskyRuns),
            f"one native generation ({RUNS} runs, n = {N})": generation(NativeRuns),
            "one evaluation (task.evaluate)": evaluation(task)}


def evaluations_in_a_row(task: ServoTask) -> list[float]:
    """Seconds of the ``i``-th of ``IN_A_ROW`` evaluations back to back after ``OPTIMISER_BEFORE`` native
    generations, the mean over ``REPEATS`` repetitions (how long the evaluation takes to warm up)."""
    evaluate, step = evaluation(task), generation(NativeRuns)
    seconds = np.zeros(IN_A_ROW)
    for repeat in range(REPEATS + 1):  # the first repetition warms up, untimed
        for _ in range(OPTIMISER_BEFORE):
            step()
        for i in range(IN_A_ROW):
            start = time.perf_counter()
            evaluate()
            if repeat:
                seconds[i] += time.perf_counter() - start
    return (seconds / REPEATS).tolist()


def main() -> None:
    torch.set_num_threads(1)
    task = ServoTask(dof=3, split="train", seed=0)
    others, calls = conditions(task), timed_calls(task)
    fastest = {(c, o): float("inf") for c in calls for o in others}
    clock = time.perf_counter
    for _ in range(ROUNDS):
        for other_name, other in others.items():
            for call_name, call in calls.items():
                for _ in range(10):  # warm up: code loaded, kernel compiled
                    other(), call()
                spent = 0.0
                for _ in range(CALLS):
                    other()
                    start = clock()
                    call()
                    spent += clock() - start
                fastest[call_name, other_name] = min(fastest[call_name, other_name], spent / CALLS)
    rows = []
    for call_name in calls:
        alone = fastest[call_name, "nothing"]
        for other_name in others:
            seconds = fastest[call_name, other_name]
            rows.append({"call": call_name, "after": other_name, "us": 1e6 * seconds, "vs_alone": seconds / alone})
            print(f"  {call_name} after {other_name}: {1e6 * seconds:.0f} us ({seconds / alone:.2f}x)", flush=True)
    row_seconds = evaluations_in_a_row(task)
    steady = float(np.median(row_seconds[IN_A_ROW // 2:]))
    for i, seconds in enumerate(row_seconds):
        rows.append({"call": "one evaluation (task.evaluate)", "after": f"{OPTIMISER_BEFORE} native generations, "
                     f"then {i} evaluations", "us": 1e6 * seconds, "vs_alone": seconds / steady})
    print("  evaluations in a row after the optimiser, against the second half's median: "
          + ", ".join(f"{s / steady:.2f}x" for s in row_seconds), flush=True)
    table = markdown_table(["call", "right after", "us", "vs after nothing"],
                           [[r["call"], r["after"], round(r["us"], 1), f"{r['vs_alone']:.2f}x"] for r in rows])
    notes = (f"{CALLS} timed calls per condition and round, each right after one piece of the other work; "
             f"{ROUNDS} rounds round robin, each condition's fastest mean. The evaluation is of the first of bench "
             f"e2e's networks (3 DOF, {task.n_tasks} moves). The last {IN_A_ROW} rows: {IN_A_ROW} evaluations back "
             f"to back after {OPTIMISER_BEFORE} native generations, each position's mean over {REPEATS} repetitions, "
             f"against the median of the second half of the row. Load average at the end: {load_average()}.")
    write_result("interference", title="What slows a run's parts (the optimiser's calls and the evaluation "
                 "right after other work)",
                 command="python -m bench interference", rows=rows, markdown=table, notes=notes)


if __name__ == "__main__":
    main()
