"""``python -m eant_torch.cli.baselines``: the interaction-matrix baselines of a servo task (see :mod:`eant_torch.tasks.baselines`)."""

from __future__ import annotations

import dataclasses
import json
import sys

from eant_torch.cli import ArgumentParser, integer, number
from eant_torch.run.config import register_schemas
from eant_torch.tasks.baselines import (
    CONDITIONS, SUCCESS_RMS, TUNE_TASKS, TUNING_SPLITS, AdaptiveGain, ConstantGain, Gain, TwoLevelGain,
    controller_table,
)
from eant_torch.tasks.servo import ALL_SPLITS, HARD_SPLITS, TASK_NAMES


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m eant_torch.cli.baselines", description="The interaction-matrix baselines of a servo task.")
    parser.add_argument("--task", required=True, choices=sorted(TASK_NAMES))
    parser.add_argument("--split", default="train", choices=ALL_SPLITS, help="hard, hard_train: 6 DOF only")
    parser.add_argument("--seed", type=integer(0), default=0)
    parser.add_argument("--conditions", default="ideal", choices=CONDITIONS,
                        help="real: noise, focal and actuation errors of conf/task/<task>_real.yaml")
    parser.add_argument("--json", action="store_true", help="one JSON object per controller")
    parser.add_argument("--closed-loop", type=integer(0), default=0, metavar="K", help="also run K look-and-move steps")
    parser.add_argument("--gain", type=number(low=0.0, low_open=True), action="append", default=[], metavar="LAMBDA",
                        help="also every interaction matrix at this constant gain (repeatable)")
    parser.add_argument("--adaptive", action="append", default=[], metavar="L0,LINF,SLOPE",
                        help="also at ViSP's adaptive gain: the gain at zero error, far from it, and the slope at "
                             "zero per mm of ||e|| (repeatable)")
    parser.add_argument("--two-level", action="append", default=[], metavar="FAR,NEAR,SWITCH",
                        help="also at gain FAR while the seen RMS marker error is above SWITCH mm, then NEAR "
                             "(repeatable)")
    parser.add_argument("--tune", action="store_true",
                        help="also the constant, adaptive and two-level gains tuned for the closed loop on the "
                             "training moves of the split's distribution (hard_train for hard; needs --closed-loop)")
    parser.add_argument("--tune-tasks", type=integer(1), default=TUNE_TASKS, metavar="N",
                        help=f"training moves to tune on (a fixed random subset; default {TUNE_TASKS})")
    args = parser.parse_args(argv)
    if args.split in HARD_SPLITS and args.task != "servo6dof":
        parser.error(f"--split {args.split} exists for servo6dof only")
    if args.tune and not args.closed_loop:
        parser.error("--tune needs --closed-loop K (the gains are tuned for the closed loop)")
    gains: list[Gain] = [ConstantGain(value) for value in args.gain]
    for flag, texts, form, kind in (("--adaptive", args.adaptive, "L0,LINF,SLOPE", AdaptiveGain),
                                    ("--two-level", args.two_level, "FAR,NEAR,SWITCH", TwoLevelGain)):
        fields = [field.name for field in dataclasses.fields(kind)]  # its three parameters, in FORM's order
        for text in texts:
            try:
                values = [float(part) for part in text.split(",")]
                if len(values) != len(fields):
                    raise ValueError(f"{len(values)} values")
                gains.append(kind(**dict(zip(fields, values))))
            except ValueError as error:
                parser.error(f"{flag} must be {form} (three numbers), got {text!r}: {error}")
    register_schemas()  # conf/task/<task>_real.yaml extends the task's structured config (run/config.py)
    try:
        rows = controller_table(args.task, split=args.split, seed=args.seed, conditions=args.conditions,
                                steps=args.closed_loop, gains=tuple(gains), tune=args.tune,
                                tune_tasks=args.tune_tasks)
    except ValueError as error:  # a task option the split or conditions cannot take
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    print(f"{args.task} ({args.split}, seed {args.seed}, {args.conditions} conditions): one-step fitness, eq. (1)"
          + (f"; closed loop, {args.closed_loop} steps (success: RMS < {SUCCESS_RMS} mm, no badness)"
             if args.closed_loop else "") + "; damped alpha fitted on train (one step)"
          + (f"; tuned gains: closed loop on {args.tune_tasks} moves of {TUNING_SPLITS[args.split]}"
             if args.tune else ""))
    print(format_table(rows, args.closed_loop))
    return 0


def format_table(rows: list[dict], steps: int) -> str:
    """The rows as text: gain and one-step fitness; with ``steps``, the closed loop's measures."""
    marks = sorted({k for k in (1, 2, 3, 5, steps) if 1 <= k <= steps})
    header = f"  {'controller':<34} {'gain':>14} {'one step':>9}"
    if steps:
        header += "".join(f" {f'@{k}':>6}" for k in marks)
        header += f" {'steps':>5} {'median':>7} {'p95':>7} {'worst':>7} {'bad':>6} {'lost':>6} {'close':>6}"
    lines = [header]
    for row in rows:
        gain = row["gain"] if row.get("adaptive") is None else ",".join(f"{v:g}" for v in row["adaptive"])
        if row["alpha"] is not None and row.get("adaptive") is None:
            gain = f"{row['alpha']:.3f}"
        line = f"  {row['controller']:<34} {gain:>14} {row['one_step']:>9.4f}"
        if steps:
            line += "".join(f" {100 * row['success_at'][k - 1]:>5.1f}%" for k in marks)
            mean = "-" if row["mean_steps"] is None else f"{row['mean_steps']:.2f}"
            line += (f" {mean:>5} {row['median_final_rms']:>7.4f} {row['p95_final_rms']:>7.4f} "
                     f"{row['worst_final_rms']:>7.3f} {100 * row['bad_rate']:>5.1f}% {100 * row['lost_rate']:>5.1f}% "
                     f"{100 * row['close_rate']:>5.1f}%")
        lines.append(line)
    if steps:
        lines.append(f"  @k: success within k steps (converged by step k and stayed); steps: mean first step below "
                     f"{SUCCESS_RMS} mm; median/p95/worst: final RMS (mm); bad: any badness; lost: a marker off the "
                     f"sensor or behind; close: nearer than the safety distance")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
