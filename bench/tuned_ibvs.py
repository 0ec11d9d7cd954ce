"""Interaction-matrix controllers with tuned gains in closed loop (docs/results/closed_loop/tuned_ibvs_<task>.md).

``python -m bench.tuned_ibvs [--task servo6dof] [--splits test hard] [--conditions real]``
runs :func:`eant_torch.tasks.baselines.controller_table` with ``tune=True``
for 10 look-and-move steps: every interaction-matrix choice at gain 1 (for
reference), damped (the one-step alpha), and at the constant, the adaptive
(ViSP ``vpAdaptiveGain``) and the two-level gain tuned on a fixed subset of
the training moves of the judged split's distribution (``hard_train`` for
``hard``) for closed-loop success first and mean steps second, under the
conditions it is judged under. The depth-free matrices are also tuned on the
judged split itself (rows ``..._on_<split>``): the best a practitioner could
do who tuned on the very tasks, an upper bound for IBVS. Beside them the
committed closed-loop networks of ``docs/results/closed_loop/`` for that
task. Writes ``tuned_ibvs_<task>.json``, ``tuned_ibvs_<task>.md`` and one success@k
plot per split (``success_at_k_<task>_<split>_<conditions>.png``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from bench.common import ROOT, markdown_table, machine_info
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.linear import Genome
from eant_torch.run.config import register_schemas
from eant_torch.tasks.baselines import (
    ADAPTIVE_LEVELS, ADAPTIVE_SLOPES, CONSTANT_GAINS, DEPTH_MODES, SUCCESS_RMS, TUNE_TASKS, TWO_LEVEL_FAR,
    TWO_LEVEL_NEAR, TWO_LEVEL_SWITCH, InteractionController, NetworkController, closed_loop, conditions_task,
    controller_table, gain_fields, tuned_gains,
)

OUT = ROOT / "docs" / "results" / "closed_loop"
STEPS = 10
# the committed networks beside the controllers, each with what it sees (task.observation)
NETWORKS = {"servo6dof": {"servo6dof_real": "paper", "servo6dof_hard_real": "ibvs",
                          "servo6dof_hard_ibvs_layer16": "ibvs", "servo6dof_hard_paper_inputs": "paper",
                          "servo6dof_closed_loop_real_k10": "paper"},
            "servo3dof": {"servo3dof_real": "ibvs", "servo3dof_real_ibvs_layer16": "ibvs",
                          "servo3dof_real_paper_inputs": "paper", "servo3dof_closed_loop_real_k10": "paper"}}
DEPTH_FREE = ("desired_depth", "mean_matrix")  # the matrices a practitioner without depth sensing can build


def network_row(name: str, task_name: str, split: str, conditions: str) -> dict[str, Any]:
    genome = Genome.load(OUT / name / "best.json")
    task = conditions_task(task_name, split=split, conditions=conditions, observation=NETWORKS[task_name][name])
    net = compile_genome(genome)
    weights = torch.tensor(genome.weights, dtype=torch.float32)[None]
    with torch.inference_mode():
        one_step = float(task.evaluate(net, weights)[0])
    return {"task": task_name, "split": split, "conditions": conditions, "controller": f"network: {name}",
            "alpha": None, "gain": "-", "adaptive": None, "one_step": one_step,
            **asdict(closed_loop(task, NetworkController(net=net), steps=STEPS))}


def shown(row: dict[str, Any]) -> bool:
    """The table's rows: networks, no move, and per matrix gain 1 and the two tuned gains."""
    name = row["controller"]
    return name.startswith("network") or name == "no_move" or "_damped" not in name


def gain_text(row: dict[str, Any]) -> str:
    if row["adaptive"] is not None:
        return "adaptive " + ", ".join(f"{v:g}" for v in row["adaptive"])
    if str(row["gain"]).startswith("two-level"):
        return row["gain"]
    return "-" if row["alpha"] is None else f"{row['alpha']:g}"


def table(rows: list[dict[str, Any]]) -> str:
    marks = (1, 2, 3, 5, STEPS)

    def pct(value: float) -> str:
        return f"{100 * value:.1f} %"

    return markdown_table(
        ["controller", "gain", *[f"success@{k}" for k in marks], "mean steps", "median final RMS (mm)",
         "95th pct (mm)", "worst (mm)", "badness", "lost", "too close", "tuned on train: success, steps"],
        [[r["controller"], gain_text(r), *[pct(r["success_at"][k - 1]) for k in marks],
          "-" if r["mean_steps"] is None else f"{r['mean_steps']:.2f}", f"{r['median_final_rms']:.4f}",
          f"{r['p95_final_rms']:.4f}", f"{r['worst_final_rms']:.3f}", pct(r["bad_rate"]), pct(r["lost_rate"]),
          pct(r["close_rate"]), tuned_text(r)] for r in rows if shown(r)])


def tuned_text(row: dict[str, Any]) -> str:
    """Success and mean steps of a tuned row on its tuning moves ('' for the others)."""
    tuned = row.get("tuned_on")
    if not tuned:
        return ""
    steps = "-" if tuned["mean_steps"] is None else f"{tuned['mean_steps']:.2f}"
    return f"{100 * tuned['success_rate']:.1f} %, {steps}"


def tuned_on_the_split(task_name: str, split: str, conditions: str, tune_tasks: int) -> list[dict[str, Any]]:
    """The depth-free matrices with every gain kind tuned on the judged split itself (an upper bound)."""
    task = conditions_task(task_name, split=split, conditions=conditions)
    tuned = tuned_gains(task_name, conditions=conditions, steps=STEPS, tune_tasks=tune_tasks, split=split,
                        modes=DEPTH_FREE)
    rows = []
    for mode, kinds in tuned.items():
        for kind, (gain, _) in kinds.items():
            result = closed_loop(task, InteractionController(task=task, mode=mode, gain=gain), steps=STEPS)
            rows.append({"task": task_name, "split": split, "conditions": conditions,
                         "controller": f"{mode}_tuned_{kind}_on_{split}", **gain_fields(gain), "one_step": None,
                         **asdict(result)})
    return rows


def plot(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    colours = dict(zip(DEPTH_MODES, ("tab:blue", "tab:green", "tab:red", "tab:purple")))
    networks = iter(("black", "darkorange", "dimgrey", "darkgoldenrod", "teal", "olive"))
    for row in rows:
        if not shown(row) or row["controller"] == "no_move":
            continue
        name = row["controller"]
        network = name.startswith("network")
        mode = next((m for m in DEPTH_MODES if name.startswith(m)), None)
        style = ("-" if network or "_adaptive" in name else "--" if "_constant" in name
                 else "-." if "_two_level" in name else ":")
        ax.plot(range(1, STEPS + 1), [100 * v for v in row["success_at"]], marker="o" if network else None,
                color=next(networks) if network else colours[mode], lw=2.2 if network else 1.3, ls=style,
                label=name.removeprefix("network: ") + f" ({gain_text(row)})" * (not network))
    ax.set_xlabel("look-and-move steps k")
    ax.set_ylabel(f"success@k (%): RMS < {SUCCESS_RMS} mm from step k on, no badness")
    ax.set_title(title)
    ax.set_xticks(range(1, STEPS + 1))
    ax.set_ylim(0, 101)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="servo6dof", choices=sorted(NETWORKS))
    parser.add_argument("--splits", nargs="+", default=["test", "hard"])
    parser.add_argument("--conditions", default="real", choices=("ideal", "real"))
    parser.add_argument("--tune-tasks", type=int, default=TUNE_TASKS)
    parser.add_argument("--out", type=Path, default=OUT, help="where the table and plots go")
    parser.add_argument("--networks-only", action="store_true",
                        help="keep the interaction-matrix rows of OUT/tuned_ibvs_<task>.json, evaluate the "
                             "networks anew")
    args = parser.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    register_schemas()  # conf/task/<task>_real.yaml extends the task's structured config (run/config.py)
    start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    kept = json.loads((out / f"tuned_ibvs_{args.task}.json").read_text()) if args.networks_only else None
    for split in args.splits:
        part = [network_row(name, args.task, split, args.conditions) for name in NETWORKS[args.task]
                if (OUT / name / "best.json").exists()]
        if kept is not None:
            part += [r for r in kept["rows"] if r["split"] == split and not r["controller"].startswith("network")]
        else:
            part += controller_table(args.task, split=split, conditions=args.conditions, steps=STEPS, tune=True,
                                     tune_tasks=args.tune_tasks)
            part += tuned_on_the_split(args.task, split, args.conditions, args.tune_tasks)
        rows += part
        name = f"success_at_k_{args.task}_{split}_{args.conditions}.png"
        plot(part, out / name, f"{args.task}, {split} split, {args.conditions} conditions")
        print(f"{split}: done ({time.perf_counter() - start:.0f} s)", flush=True)
    seconds = time.perf_counter() - start if kept is None else kept["seconds"]
    command = (f"python -m bench.tuned_ibvs --task {args.task} --splits {' '.join(args.splits)} "
               f"--conditions {args.conditions}" + (f" --tune-tasks {args.tune_tasks}"
                                                    if args.tune_tasks != TUNE_TASKS else ""))
    machine = machine_info() if kept is None else kept["machine"]
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if kept is None else kept["load"]
    networks_date = time.strftime("%Y-%m-%d")  # the network rows are evaluated anew on every run
    (out / f"tuned_ibvs_{args.task}.json").write_text(json.dumps(
        {"command": command, "machine": machine, "seconds": seconds, "load": load, "networks_date": networks_date,
         "rows": rows}, indent=1) + "\n")
    text = ["# Interaction-matrix controllers with tuned gains, in closed loop", "",
            f"Command: `{command}`  ",
            f"Date: {machine['date']}; machine: {machine['cpu']}, {machine['cores']} cores, torch {machine['torch']}, "
            f"Python {platform.python_version()}, 1 torch thread; {seconds:.0f} s; load average at the end: {load}."
            + (f" The network rows evaluated anew on {networks_date} (`--networks-only`)." if kept else ""),
            "", __doc__.split("\n\n", 1)[1].strip(), "",
            f"Tuning: {args.tune_tasks:,} training moves of the judged split's distribution (`train` for `test`, "
            f"`hard_train` for `hard`; a fixed random subset of the "
            f"{'58,677' if args.task == 'servo6dof' else '1,023'}; all of them where there are fewer) under the "
            f"conditions the splits are judged under (`{args.conditions}`: the training split's own draws); "
            "constant gains "
            f"{', '.join(f'{g:g}' for g in CONSTANT_GAINS)}; adaptive `lambda(||e||) = (l0 - linf) exp(-slope "
            f"||e|| / (l0 - linf)) + linf` with `(l0, linf)` every ordered pair of distinct values of "
            f"{', '.join(f'{g:g}' for g in ADAPTIVE_LEVELS)} and `|slope|` in "
            f"{', '.join(f'{g:g}' for g in ADAPTIVE_SLOPES)} per mm of `||e||` (the seen feature error's norm "
            "on the sensor), signed as `l0 - linf`; two-level gains `far/near@switch`: `far` while the seen RMS "
            "marker error is above `switch` mm, then `near`, with far in "
            f"{', '.join(f'{g:g}' for g in TWO_LEVEL_FAR)}, "
            f"near in {', '.join(f'{g:g}' for g in TWO_LEVEL_NEAR)} (below far) and switch in "
            f"{', '.join(f'{g:g}' for g in TWO_LEVEL_SWITCH)} mm; the best by success, then by mean steps. Rows "
            "`..._on_<split>`: the depth-free matrices tuned the same way on the judged split itself (an upper "
            f"bound for IBVS). The `_damped` rows (the one-step alpha) are in `tuned_ibvs_{args.task}.json` only.", "",
            f"success@k: the share of tasks that end below {SUCCESS_RMS} mm RMS after {STEPS} steps with no "
            "badness on the way and are below it at every step from k on (success@10 is the success rate); mean "
            "steps: over the successes, the first step below the threshold; final RMS: the true image's RMS "
            "marker error after the last step (median, 95th percentile, worst task); badness: any step with a "
            "marker off the sensor or behind the camera (lost) or the camera nearer than 50 mm to a marker "
            "(too close).", ""]
    for split in args.splits:
        text += [f"## {args.task}, {split} split, {args.conditions} conditions", "",
                 table([r for r in rows if r["split"] == split]), "",
                 f"![success@k]({f'success_at_k_{args.task}_{split}_{args.conditions}.png'})", ""]
    (out / f"tuned_ibvs_{args.task}.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
