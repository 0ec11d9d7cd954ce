"""``python -m eant_torch.cli.baselines``: the interaction-matrix baselines of a servo task (see :mod:`eant_torch.tasks.baselines`)."""

from __future__ import annotations

import argparse
import json
import sys

from eant_torch.tasks.baselines import CONDITIONS, SUCCESS_RMS, controller_table
from eant_torch.tasks.servo import ALL_SPLITS, TASK_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eant_torch.cli.baselines", description="The interaction-matrix baselines of a servo task.")
    parser.add_argument("--task", required=True, choices=sorted(TASK_NAMES))
    parser.add_argument("--split", default="train", choices=ALL_SPLITS, help="hard: 6 DOF only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conditions", default="ideal", choices=CONDITIONS,
                        help="real: noise, focal and actuation errors of conf/task/<task>_real.yaml")
    parser.add_argument("--json", action="store_true", help="one JSON object per controller")
    parser.add_argument("--closed-loop", type=int, default=0, metavar="K", help="also run K look-and-move steps")
    args = parser.parse_args(argv)
    if args.split == "hard" and args.task != "servo6dof":
        parser.error("--split hard exists for servo6dof only")
    if args.closed_loop < 0:
        parser.error("--closed-loop must be >= 0")
    rows = controller_table(args.task, split=args.split, seed=args.seed, conditions=args.conditions,
                            steps=args.closed_loop)
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    print(f"{args.task} ({args.split}, seed {args.seed}, {args.conditions} conditions): one-step fitness, eq. (1)"
          + (f"; closed loop, {args.closed_loop} steps (success: RMS < {SUCCESS_RMS} mm, no badness)"
             if args.closed_loop else "") + "; alpha fitted on train")
    header = f"  {'controller':<22} {'alpha':>6} {'one step':>9}"
    if args.closed_loop:
        header += f" {'success':>8} {'steps':>6} {'final RMS':>10} {'bad':>6}"
    print(header)
    for row in rows:
        line = f"  {row['controller']:<22} {row['alpha']:>6.3f} {row['one_step']:>9.4f}"
        if args.closed_loop:
            steps = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.2f}"
            line += (f" {100 * row['success_rate']:>7.1f}% {steps:>6} {row['final_rms']:>10.4f} "
                     f"{100 * row['bad_rate']:>5.1f}%")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
