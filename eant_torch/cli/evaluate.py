"""Evaluate a saved network: ``python -m eant_torch.cli.evaluate RUN_DIR --split test``.

The network is a genome file (e.g. a run's ``best.json``) or a run directory
(its ``best.json``); without ``--task`` the task is the run's, as ``run.json``
names it and ``config.yaml`` set its options.

Prints the fitness of the genome's own weights on a task (and, for the
visual-servoing tasks, ``--closed-loop K`` results; for the pole tasks the
balanced steps and generalisation score), as a table or, with ``--json``,
as one JSON object.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from eant_torch.cli import ArgumentParser, check_fits, fail, integer
from eant_torch.genome.linear import Genome, GenomeError
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.registry import make_task, task_names
from eant_torch.tasks.servo import ServoTask


def saved_run(path: str | Path, task: str | None = None) -> tuple[Path, str, dict[str, Any]]:
    """The genome file at ``path`` (a genome file or a run directory, then its ``best.json``), the task
    to score it on (``task``, else the run's ``run.json`` task) and, for the run's own task, the task
    options its ``config.yaml`` set (a data set's seed, a Gymnasium environment id)."""
    path = Path(path)
    genome = path / "best.json" if path.is_dir() else path
    if task is not None:
        return genome, task, {}
    run_dir = genome.parent
    info_path = run_dir / "run.json"
    if not info_path.is_file():
        raise ValueError(f"--task is needed: {genome} is not in a run directory (no run.json beside it)")
    try:
        info = json.loads(info_path.read_text())
        name = info.get("task") if isinstance(info, dict) else None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{info_path}: not readable JSON ({error}); pass --task") from None
    if not isinstance(name, str) or name not in task_names():
        raise ValueError(f"--task is needed: {info_path} names no task config (task: {name!r}; a task object "
                         "passed to eant_torch.evolve has none)")
    return genome, name, _run_task_options(run_dir / "config.yaml")


def _run_task_options(path: Path) -> dict[str, Any]:
    """The task node of a run's ``config.yaml`` without its target, split and kernel choice ({} without one)."""
    if not path.is_file():
        return {}
    from omegaconf import OmegaConf

    try:
        node = OmegaConf.to_container(OmegaConf.load(path)).get("task") or {}
    except Exception as error:  # noqa: BLE001 - any YAML or OmegaConf error of a damaged file
        raise ValueError(f"{path}: not a readable run config ({type(error).__name__}); pass --task") from None
    return {k: v for k, v in node.items() if k not in ("_target_", "split", "compiled")}


def evaluate(genome: Genome, task_name: str, *, split: str | None = None, closed_loop: int = 0,
             task_options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Fitness (and the task's own report) of ``genome``'s weights on the named task (with ``task_options``)."""
    options: dict[str, Any] = dict(task_options or {})
    if split is not None:
        options["split"] = split
    if closed_loop < 0:
        raise ValueError(f"--closed-loop must be >= 0 steps, got {closed_loop}")
    task = make_task(task_name, eager=True, **options)
    if closed_loop and not isinstance(task, ServoTask):
        raise ValueError(f"--closed-loop runs look-and-move steps of the visual-servoing tasks; task {task_name!r} "
                         f"is a {type(task).__name__}")
    check_fits(genome, task, task_name)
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
    parser = ArgumentParser(prog="python -m eant_torch.cli.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("genome", help="an eant-genome/1 JSON file (e.g. a run's best.json) or a run directory")
    parser.add_argument("--task", default=None, choices=task_names(),
                        help="the task config (default: the run's, from run.json and config.yaml)")
    parser.add_argument("--split", default=None, help="train or test (tasks that have splits)")
    parser.add_argument("--closed-loop", type=integer(0), default=0, metavar="K",
                        help="also run K steps of look-and-move (visual servoing)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    try:
        path, task_name, task_options = saved_run(args.genome, args.task)
        genome = Genome.load(path)
        result = evaluate(genome, task_name, split=args.split, closed_loop=args.closed_loop, task_options=task_options)
    except (OSError, GenomeError, ValueError) as error:
        return fail(error)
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
