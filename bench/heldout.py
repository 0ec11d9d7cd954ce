"""How trained 3 DOF controllers do on start poses they were never scored on.

``python -m bench.heldout GENOME.json|RUN_DIR [...] [--seeds 1-5] [--out FILE.md]``

Scores each genome (eq. 1) on the train and test splits of scene seed 0 (the
ones every run uses) and on the test splits of scene seeds ``--seeds``: fresh
sets of 1,023 start poses drawn from the same distribution. A controller that
generalises scores alike on all of them; one that fails on a few poses at the
edge of the training inputs shows it on some sets and not on others (one pose
with a 2 mm^2 error moves eq. 1 from -0.065 to -0.08). Also printed: the
largest per-pose error on each set.

A run directory stands for its final population (``checkpoint.json``), one
row per member, train-best first: what choosing the champion on a fresh set
(the first of ``--seeds``) instead of on the training poses would deliver.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.common import markdown_table  # noqa: E402
from bench.search_study import seed_list  # noqa: E402
from eant_torch.run.checkpoint import load_checkpoint  # noqa: E402
from eant_torch.genome.linear import Genome  # noqa: E402
from eant_torch.genome.compiler import CompiledNetwork, compile_genome  # noqa: E402
from eant_torch.tasks.servo import ServoTask  # noqa: E402


def scores(task: ServoTask, net: CompiledNetwork) -> tuple[float, float]:
    """(eq. 1, the largest per-pose error in mm^2) of ``net`` on ``task``, in float32 as runs score it."""
    with torch.inference_mode():
        errors = task.errors_of_motion(net(task.inputs_as(torch.float32))).double()
    return float(-errors.mean().sqrt()), float(errors.max())


def genomes(path: Path) -> list[tuple[str, Genome]]:
    """``path``'s genome, or the final population of the run in directory ``path`` (train-best first)."""
    if path.is_file():
        return [(str(path), Genome.load(path))]
    loaded = load_checkpoint(path)
    assert loaded is not None  # main() checked that checkpoint.json exists
    population = sorted(loaded[0].population, key=lambda m: -m.fitness)
    return [(f"{path} member {m.id}", m.genome) for m in population]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("genomes", nargs="+", type=Path)
    parser.add_argument("--seeds", default="1-5", help="scene seeds of the fresh test sets (default 1-5)")
    parser.add_argument("--out", type=Path, help="also write the table to this markdown file")
    args = parser.parse_args(argv)
    missing = [str(p) for p in args.genomes if not (p.is_file() or (p / "checkpoint.json").is_file())]
    if missing:
        parser.error(f"neither a genome file nor a run directory with a checkpoint: {', '.join(missing)}")
    if args.out is not None and args.out.exists():
        parser.error(f"{args.out} exists; remove it or choose another --out")
    torch.set_num_threads(1)
    sets = [("train", 0), ("test", 0)] + [("test", s) for s in seed_list(args.seeds)]
    tasks = [ServoTask(dof=3, split=split, seed=seed) for split, seed in sets]
    rows = []
    for path, genome in [named for path in args.genomes for named in genomes(path)]:
        net = compile_genome(genome)
        measured = [scores(task, net) for task in tasks]
        rows.append([path] + [f"{f:.4f} ({worst:.2f})" for f, worst in measured])
    table = markdown_table(["genome"] + [f"{split}, scene seed {seed}" for split, seed in sets], rows)
    text = ("Eq. (1) on each set of 1,023 start poses, and in brackets the largest per-pose error (mm^2).\n\n"
            f"Command: `python -m bench.heldout {' '.join(str(p) for p in args.genomes)} --seeds {args.seeds}`\n\n"
            + table + "\n")
    print(text)
    if args.out is not None:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
