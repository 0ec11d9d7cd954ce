"""One exploration generation of cmaes_few on the 3 DOF task: serial vs process pool vs Ray, per backend.

A population of 8 is grown serially (generations 0-3), then the same next
generation (8 exploitation jobs of 3 CMA-ES runs each, capped at
``MAX_GENERATIONS`` CMA-ES generations so the benchmark fits a few minutes)
is timed on each executor; every executor must give the serial result.
Workers are started, have built the task and compiled its fitness kernel
(one evaluation) before the clock starts, as they have after the first
generation of a run. ``ROUNDS`` rounds over the executors, round robin, each
executor's fastest round reported (on a shared 2-core machine one timing of
the same code can be 30 % off the next). All of it for each CMA-ES backend
of ``BACKENDS`` (the default).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.common import load_average, markdown_table, write_result  # noqa: E402
from eant_torch.executors import ProcessExecutor, RayExecutor, SerialExecutor  # noqa: E402
from eant_torch.exploitation.cmaes import CMAES  # noqa: E402
from eant_torch.search.exploration import Exploration, ExplorationState  # noqa: E402
from eant_torch.genome.linear import minimal  # noqa: E402
from eant_torch.genome.mutation import StructuralMutation  # noqa: E402
from eant_torch.genome.compiler import compile_genome  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402

MAX_GENERATIONS = 300
POPULATION = 8
ROUNDS = 3
BACKENDS = ("cholesky",)


def _warm_up(task: ServoTask) -> int:
    """Build the task and compile its kernel in this worker: one evaluation of the minimal network, under
    inference mode as a run evaluates (a graph compiled in grad mode does not serve it: dynamo guards on
    the mode and recompiles, 1.5-2.5 s that the first job in each worker would pay)."""
    genome = minimal(task.n_inputs, task.n_outputs)
    with torch.inference_mode():
        task.evaluate(compile_genome(genome), torch.tensor(genome.weights, dtype=torch.float32).expand(2, -1))
    return task.n_inputs


def exploration(executor, backend: str = "cholesky") -> Exploration:
    return Exploration(
        task=ServoTask(dof=3, split="train", seed=0), exploiter=CMAES(
            window=5000, tol_improvement=1e-5, tol_std=5e-4, max_generations=MAX_GENERATIONS, backend=backend),
        mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5,
                                    input_fraction=0.5),
        executor=executor, seed=0, population=POPULATION,
    )


def time_generation(executor, state: ExplorationState, backend: str) -> tuple[float, ExplorationState]:
    run = exploration(executor, backend)
    list(executor.run(_warm_up, [(run.task,)] * (2 * executor.workers)))  # start workers, compile the kernel
    start = time.perf_counter()
    new = run.next_generation(state)
    return time.perf_counter() - start, new


def main() -> None:
    torch.set_num_threads(1)
    state = exploration(SerialExecutor()).run(3)
    executors = {
        "serial": SerialExecutor,
        "process, 1 worker": lambda: ProcessExecutor(workers=1),
        "process, 2 workers": lambda: ProcessExecutor(workers=2),
        "ray, 1 worker": lambda: RayExecutor(workers=1),
        "ray, 2 workers": lambda: RayExecutor(workers=2),
    }
    rows = []
    for backend in BACKENDS:
        seconds: dict[str, list[float]] = {name: [] for name in executors}
        same: dict[str, bool] = dict.fromkeys(executors, True)
        reference = None
        for round_ in range(ROUNDS):
            for name, make in executors.items():
                with make() as executor:
                    spent, new = time_generation(executor, state, backend)
                result = (new.history[-1]["best_train"], new.history[-1]["fevals"], new.best.genome.to_dict())
                reference = reference or result
                same[name] = same[name] and result == reference
                seconds[name].append(spent)
                print(f"{backend} round {round_ + 1}: {name:<20} {spent:8.2f} s", flush=True)
        fevals = new.fevals - state.fevals
        serial = min(seconds["serial"])
        rows += [{"backend": backend, "executor": name, "seconds": min(times), "rounds_s": times,
                  "jobs": len(state.population), "fevals": fevals, "speedup": serial / min(times),
                  "median_speedup": float(np.median(seconds["serial"]) / np.median(times)),
                  "same_result_as_serial": same[name]} for name, times in seconds.items()]
    table = markdown_table(
        ["backend", "executor", "jobs", "fevals", "seconds (fastest)", "every round, s", "speedup vs serial",
         "median rounds' speedup", "same result"],
        [[r["backend"], r["executor"], r["jobs"], r["fevals"], r["seconds"],
          " ".join(f"{t:.2f}" for t in r["rounds_s"]), r["speedup"], r["median_speedup"], r["same_result_as_serial"]]
         for r in rows])
    write_result("executor", title="One cmaes_few exploration generation (3 DOF): executors",
                 command="python -m bench executor", rows=rows, markdown=table,
                 notes=f"Population {POPULATION} grown serially first; CMA-ES capped at {MAX_GENERATIONS} "
                       f"generations per run; one torch thread per process; {ROUNDS} rounds over the executors, "
                       "each executor's fastest kept; worker start-up and the kernel's compilation (one warm-up "
                       f"evaluation per worker) not timed. Load average at the end: {load_average()}.")


if __name__ == "__main__":
    main()
