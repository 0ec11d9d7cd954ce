"""Evaluate a saved network: ``python -m eant_torch.cli.evaluate best.json --task servo3dof --split test``.

Prints the fitness of the genome's own weights on a task (and, for the
visual-servoing tasks, ``--closed-loop K`` results; for the pole tasks the
balanced steps and generalisation score), as a table or, with ``--json``,
as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import torch

from eant_torch.genome.linear import Genome, GenomeError
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.registry import make_task, task_names
from eant_torch.tasks.servo import ServoTask


def evaluate(genome: Genome, task_name: str, *, split: str | None = None, closed_loop: int = 0) -> dict[str, Any]:
    """Fitness (and the task's own report) of ``genome``'s weights on the named task."""
    options: dict[str, Any] = {} if split is None else {"split": split}
    if closed_loop < 0:
        raise ValueError(f"--closed-loop must be >= 0 steps, got {closed_loop}")
    task = make_task(task_name, eager=True, **options)
    if closed_loop and not isinstance(task, ServoTask):
        raise ValueError(f"--closed-loop runs look-and-move steps of the visual-servoing tasks; task {task_name!r} "
                         f"is a {type(task).__name__}")
    if (genome.n_inputs, genome.n_outputs) != (task.n_inputs, task.n_outputs):
        raise ValueError(f"the genome has {genome.n_inputs} inputs and {genome.n_outputs} outputs; task "
                         f"{task_name!r} needs {task.n_inputs} and {task.n_outputs}")
    net = compile_genome(genome)
    weights = torch.tensor(genome.weights, dtype=torch.float32)
    with torch.inference_mode():
        result: dict[str, Any] = {"task": task_name, "weights": len(genome), "hidden": genome.n_hidden,
                                  "jumpers": genome.n_jumpers, "fitness": float(task.evaluate(net, weights[None])[0])}
        if split is not None:
            result["split"] = split
        report = getattr(task, "report", None)
        if report is not None:
            result.update(report(net, weights))
        if closed_loop:
            from eant_torch.tasks.baselines import closed_loop_report

            result["closed_loop"] = closed_loop_report(task, net, weights, steps=closed_loop)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eant_torch.cli.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("genome", help="an eant-genome/1 JSON file, e.g. a run's best.json")
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--split", default=None, help="train or test (tasks that have splits)")
    parser.add_argument("--closed-loop", type=int, default=0, metavar="K",
                        help="also run K steps of look-and-move (visual servoing)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    try:
        genome = Genome.load(args.genome)
        result = evaluate(genome, args.task, split=args.split, closed_loop=args.closed_loop)
    except (OSError, GenomeError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        print(genome.render()[:120])
        for key, value in result.items():
            text = f"{value:.6g}" if isinstance(value, float) else value
            print(f"  {key:<18} {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
