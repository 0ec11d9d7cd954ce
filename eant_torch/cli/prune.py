"""``python -m eant_torch.cli.prune``: prune a saved network within a fitness tolerance (see :mod:`eant_torch.search.pruning`)."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

from eant_torch.cli import ArgumentParser, check_fits, fail, integer, number
from eant_torch.genome.linear import Genome, GenomeError
from eant_torch.search.pruning import Pruner, prune_and_save


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}_pruned.json")


def main(argv: Sequence[str] | None = None) -> int:
    from eant_torch.cli.evaluate import saved_run
    from eant_torch.tasks.registry import make_task, task_names, task_options

    parser = ArgumentParser(prog="python -m eant_torch.cli.prune", description="Prune a saved network within a fitness tolerance.")
    parser.add_argument("genome", type=Path, help="an eant-genome/1 JSON file (e.g. a run's best.json) or a run directory")
    parser.add_argument("--task", default=None, choices=task_names(),
                        help="the task config (default: the run's, from run.json and config.yaml)")
    parser.add_argument("--tolerance", type=number(low=0.0), default=0.005,
                        help="largest allowed fitness loss, relative to the input's |fitness| (default 0.005)")
    parser.add_argument("--absolute", action="store_true", help="the tolerance is absolute, not relative")
    parser.add_argument("--output", type=Path, default=None, help="where to write (default: <input>_pruned.json)")
    parser.add_argument("--overwrite", action="store_true", help="allow replacing an existing file")
    parser.add_argument("--generations", type=int, default=50, help="CMA-ES generations per re-optimisation")
    parser.add_argument("--reoptimise", type=int, default=4, help="candidates re-optimised per round")
    parser.add_argument("--seed", type=integer(0), default=0)
    args = parser.parse_args(argv)
    try:
        path, task_name, options = saved_run(args.genome, args.task)
        output = args.output or default_output(path)
        if output.exists() and not args.overwrite:
            raise ValueError(f"{output} exists; pass --overwrite to replace it")
        genome = Genome.load(path)
        pruner = Pruner(tolerance=args.tolerance, absolute=args.absolute, reoptimise=args.reoptimise,
                        generations=args.generations, seed=args.seed)
        task = make_task(task_name, eager=True, **options)
        check_fits(genome, task, task_name)
        test_task = (make_task(task_name, eager=True, split="test", **options)
                     if "split" in task_options(task_name) else None)
        record = prune_and_save(genome, task, test_task, output, pruner=pruner)
    except (OSError, GenomeError, ValueError) as error:
        return fail(error)
    print(json.dumps({"output": str(output), **{k: v for k, v in record.items() if k != "removed"},
                      "n_removed": len(record["removed"])}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
