"""Re-optimising the weights of a saved network with CMA-ES (the paper's Fig. 7 experiment).

``python -m eant_torch.cli.reoptimise best.json --task servo6dof --seeds 3 --max-fevals 60000 --out DIR``
keeps the structure and runs one CMA-ES run per seed on its non-output
weights, from its own weights (the paper: networks of 175-200 weights grown
by EANT, re-optimised for up to 456,000 evaluations in 41 days). It writes
``DIR/curves.json`` (best fitness against evaluations, per seed),
``DIR/fitness_vs_fevals.png`` and ``DIR/best.json`` (the best result, with
its train and test fitness); ``DIR`` must not hold results already.
``--subsample`` scores candidates on that many training cases (each
generation's best on all of them). ``--grow-to W`` first grows the network
with the paper's structural mutation (sub-networks on half the inputs,
forward jumpers added and removed; new weights 0, so its fitness is
unchanged) until it has at least ``W`` weights, and saves that start as
``DIR/start.json``: the paper's 175-200-weight networks from a smaller
champion. ``--task-option KEY=VALUE`` (repeatable) sets a task option, e.g.
``objective=closed_loop steps=5`` to tune a one-step champion for closed loop.
``--ibvs-gain G`` (a servo task with ``observation=ibvs``, no genome file)
starts from the network that is IBVS at the constant gain ``G``
(:func:`eant_torch.tasks.servo.ibvs_network`), also saved as ``DIR/start.json``;
``--ibvs-schedule S`` gives each output a tanh neuron on its own command
component (``tanh(S command_k)``, output weight 0), a gain that can bend;
``--ibvs-hidden H`` instead a layer of ``H`` tanh neurons beside the direct
connections (seeded input weights, output weights 0: the fixed-network control).
``--train-cases N`` trains on a fixed random sample of ``N`` training cases
(every candidate on the same ones: no full-set scoring each generation, the
cost that dominates ``--subsample`` on 6 DOF); ``curves.json`` then also
gives the best network's fitness on the whole training set.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np
import torch
import yaml

from eant_torch.cli import ArgumentParser, check_fits, fail, integer, number
from eant_torch.exploitation import CMAES
from eant_torch.run.checkpoint import RunWriteError, atomic_write_bytes, atomic_write_text
from eant_torch.search.exploration import evaluate_genome
from eant_torch.genome.linear import Genome, GenomeError
from eant_torch.genome.mutation import StructuralMutation
from eant_torch.tasks.base import Subsampled
from eant_torch.tasks.servo import ServoTask, ibvs_network
from eant_torch.tasks.servo_scene import TEST_SPLITS

MAX_GROW = 100_000  # --grow-to: weights (CMA-ES on more is out of reach)
PAPER_MUTATION = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5,
                                    input_fraction=0.5)


def grow(genome: Genome, *, weights: int, rng: np.random.Generator,
         mutation: StructuralMutation = PAPER_MUTATION) -> Genome:
    """``genome`` after structural mutations until it has at least ``weights`` weights (genes)."""
    next_id = genome.max_neuron_id() + 1
    while len(genome) < weights:
        genome, next_id, _, _ = mutation.mutate(genome, rng, next_id=next_id)
    return genome


def task_option(text: str) -> tuple[str, object]:
    """``"steps=5"`` -> ``("steps", 5)``: the value read as YAML, as a Hydra override reads it."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"a task option is KEY=VALUE, got {text!r}")
    return key, yaml.safe_load(value)


def reoptimiser(*, seeds: int, sigma0: float, subsample: int | None, progress_every: int = 10) -> CMAES:
    """The CMA-ES of :func:`reoptimise`: no stop but the budget (raises ``ValueError`` for a bad argument)."""
    return CMAES(sigma0=sigma0, runs=seeds, keep=seeds, max_generations=10**9, window=10**9, tol_improvement=0.0,
                 tol_std=0.0, subsample=subsample, progress_every=progress_every)


class Progress:
    """The evaluations spent against the budget: a tqdm bar on a terminal, else a line every ``every`` seconds."""

    def __init__(self, *, seeds: int, max_fevals: int, stream: TextIO | None = None, every: float = 30.0):
        self.stream, self.seeds, self.max_fevals, self.every = stream or sys.stderr, seeds, max_fevals, every
        self.last = time.monotonic()
        self.bar = None
        if self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=seeds * max_fevals, unit="fevals", file=self.stream, dynamic_ncols=True,
                            leave=False)

    def update(self, seed: int, fevals: int, best: float) -> None:
        """Seed ``seed`` (from 0) has spent ``fevals``; its best fitness so far is ``best``."""
        if self.bar is not None:
            self.bar.n = seed * self.max_fevals + min(fevals, self.max_fevals)
            self.bar.set_postfix(seed=seed, best=f"{best:.6g}", refresh=True)
        elif time.monotonic() - self.last >= self.every:
            self.last = time.monotonic()
            print(f"seed {seed + 1}/{self.seeds}: {fevals:,} of {self.max_fevals:,} evaluations, best {best:.6g}",
                  file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def reoptimise(genome: Genome, task, *, seeds: int, max_fevals: int, sigma0: float, subsample: int | None,
               progress_every: int = 10, progress: Progress | None = None) -> tuple[list[dict], float]:
    """One CMA-ES run per seed; each run's best-so-far against its evaluations, and the seconds it all took."""
    cma = reoptimiser(seeds=seeds, sigma0=sigma0, subsample=subsample, progress_every=progress_every)
    curves = []
    started = time.perf_counter()
    for index, seed in enumerate(np.random.SeedSequence(0).spawn(seeds)):
        trace: list[tuple[int, float]] = []

        def report(info: Mapping[str, float], index: int = index, trace: list = trace) -> None:
            trace.append((int(info["fevals"]), float(info["best"])))
            if progress is not None:
                progress.update(index, *trace[-1])

        (result,) = cma.run_batch(genome, task, [seed], max_fevals=max_fevals, progress=report)
        curves.append({"fevals": [f for f, _ in trace], "best": [b for _, b in trace], "final": result.fitness,
                       "genome": result.genome})
    return curves, time.perf_counter() - started


def plot(curves: list[dict], start: float, path: Path, title: str) -> None:
    """The curves as a PNG at ``path``, written whole or not at all."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, curve in enumerate(curves):
        ax.plot([0, *curve["fevals"]], [start, *curve["best"]], label=f"seed {i}")
    ax.set_xlabel("fitness evaluations")
    ax.set_ylabel("best train fitness")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def main(argv: Sequence[str] | None = None) -> int:
    from eant_torch.tasks.registry import make_task, task_names, task_options

    parser = ArgumentParser(prog="python -m eant_torch.cli.reoptimise", description=__doc__.splitlines()[0])
    parser.add_argument("genome", type=Path, nargs="?", help="an eant-genome/1 JSON file, e.g. a run's best.json")
    parser.add_argument("--ibvs-gain", type=number(low=0.0, low_open=True), default=None, metavar="G",
                        help="start from IBVS at the constant gain G instead (task option observation=ibvs)")
    parser.add_argument("--ibvs-schedule", type=number(low=0.0, low_open=True), default=None, metavar="S",
                        help="with --ibvs-gain: a tanh neuron per output on its command component, tanh(S c_k)")
    parser.add_argument("--ibvs-hidden", type=integer(1, 1024), default=None, metavar="H",
                        help="with --ibvs-gain: a layer of H tanh neurons beside the direct connections")
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--seeds", type=integer(1), default=3)
    parser.add_argument("--max-fevals", type=integer(1), default=60_000, help="evaluations per seed")
    parser.add_argument("--sigma0", type=number(low=0.0, low_open=True), default=0.3)
    parser.add_argument("--subsample", type=integer(1), default=None)
    parser.add_argument("--train-cases", type=int, default=None, metavar="N",
                        help="train on a fixed random sample of N training cases (seed 0)")
    parser.add_argument("--grow-to", type=integer(1, MAX_GROW), default=None, metavar="W",
                        help="first grow the network to at least W weights (seeded by --grow-seed)")
    parser.add_argument("--grow-seed", type=integer(0), default=0)
    parser.add_argument("--task-option", type=task_option, action="append", default=[], metavar="KEY=VALUE",
                        help="a task option (repeatable), e.g. objective=closed_loop")
    parser.add_argument("--out", type=Path, required=True, help="a new directory for the results")
    args = parser.parse_args(argv)
    options = dict(args.task_option)
    try:
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} is a file; choose a new directory")
        if args.out.exists() and any(args.out.iterdir()):
            raise ValueError(f"{args.out} already holds files; choose a new directory")
        reoptimiser(seeds=args.seeds, sigma0=args.sigma0, subsample=args.subsample)
        if (args.genome is None) == (args.ibvs_gain is None):
            raise ValueError("give a genome file or --ibvs-gain G, not both")
        if (args.ibvs_schedule is not None or args.ibvs_hidden is not None) and args.ibvs_gain is None:
            raise ValueError("--ibvs-schedule and --ibvs-hidden need --ibvs-gain")
        full_train = task = make_task(args.task, **options)
        if args.ibvs_gain is None:
            genome = Genome.load(args.genome)
        elif isinstance(task, ServoTask):
            genome = ibvs_network(task, args.ibvs_gain, schedule=args.ibvs_schedule, hidden=args.ibvs_hidden or 0)
        else:
            raise ValueError(f"--ibvs-gain needs a servo task, got {args.task}")
        check_fits(genome, task, args.task)
        if args.subsample is not None and isinstance(task, Subsampled) and args.subsample > task.n_tasks:
            raise ValueError(f"--subsample must be at most the task's {task.n_tasks:,} training cases, "
                             f"got {args.subsample:,}")
        if args.grow_to is not None:
            genome = grow(genome, weights=args.grow_to, rng=np.random.default_rng(args.grow_seed))
        if args.train_cases is not None:
            if not isinstance(task, Subsampled) or not 1 <= args.train_cases <= task.n_tasks:
                raise ValueError(f"--train-cases needs a task of cases and 1 <= N <= their number, "
                                 f"got {args.train_cases}")
            cases = np.sort(np.random.default_rng(0).choice(task.n_tasks, size=args.train_cases, replace=False))
            task = task.subset(cases)
        test = (make_task(args.task, **{**options, "split": TEST_SPLITS.get(options.get("split", "train"), "test")})
                if "split" in task_options(args.task) else None)
    except (OSError, GenomeError, ValueError) as error:
        return fail(error)
    torch.set_num_threads(1)
    start = evaluate_genome(task, genome)
    progress = Progress(seeds=args.seeds, max_fevals=args.max_fevals)
    try:
        curves, seconds = reoptimise(genome, task, seeds=args.seeds, max_fevals=args.max_fevals,
                                     sigma0=args.sigma0, subsample=args.subsample, progress=progress)
    finally:
        progress.close()
    best = max(curves, key=lambda c: c["final"])
    schedule = "" if args.ibvs_schedule is None else f", schedule={args.ibvs_schedule:g}"
    schedule += "" if args.ibvs_hidden is None else f", hidden={args.ibvs_hidden}"
    origin = str(args.genome) if args.ibvs_gain is None else f"ibvs_network(gain={args.ibvs_gain:g}{schedule})"
    record = {"genome": origin,
              "task": args.task, "task_options": options, "weights": len(genome),
              "start_fitness": start,
              "seeds": args.seeds, "max_fevals": args.max_fevals, "sigma0": args.sigma0, "subsample": args.subsample,
              "train_cases": args.train_cases,
              "best_train_fitness_all_cases": (None if args.train_cases is None
                                               else evaluate_genome(full_train, best["genome"])),
              "seconds": seconds, "final": [c["final"] for c in curves],
              "best_test_fitness": None if test is None else evaluate_genome(test, best["genome"]),
              "curves": [{k: c[k] for k in ("fevals", "best", "final")} for c in curves]}
    record["grown"] = None if args.grow_to is None else {"to": args.grow_to, "seed": args.grow_seed}
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        if args.grow_to is not None or args.ibvs_gain is not None:
            atomic_write_text(args.out / "start.json", json.dumps(genome.to_dict(), indent=1) + "\n")
        atomic_write_text(args.out / "curves.json", json.dumps(record, indent=1) + "\n")
        atomic_write_text(args.out / "best.json", json.dumps(best["genome"].to_dict(), indent=1) + "\n")
        plot(curves, start, args.out / "fitness_vs_fevals.png",
             f"{'IBVS start' if args.genome is None else args.genome.name}: {len(genome)} weights, {args.task}, "
             "CMA-ES re-optimisation")
    except (RunWriteError, OSError) as error:  # a full disk: one line, no partial file
        return fail(error, 1)
    print(json.dumps({k: v for k, v in record.items() if k != "curves"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
