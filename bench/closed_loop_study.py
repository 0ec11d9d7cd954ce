"""Evolved controllers against the practitioners' baselines in closed loop (docs/results/closed_loop/).

``python -m bench.closed_loop_study [--workers 2]`` trains one network per
(objective, conditions, budget) on 3 DOF with ``train.py`` (the real entry point;
``outputs/closed_loop/<name>/``, resumed if already there), tunes the
networks of :data:`TUNED` (the 6 DOF one-step champion, a 3 DOF network) for
the closed loop with ``python -m eant_torch.cli.reoptimise`` (skipped where its
``best.json`` exists), copies each
run's artefacts to ``docs/results/closed_loop/<name>/``, then runs every
network and every baseline of :func:`eant_torch.tasks.baselines.controller_table`
for 10 look-and-move steps on the test split, under ideal and under
realistic conditions (``conf/task/servo3dof_real.yaml``), and writes
``results.json``, ``results.md`` and ``rms_per_step.png``. A network is
named ``<task>_<objective>_<conditions it was trained under>``; the
README's one-step run (``docs/results/paper_3dof/cmaes_few_seed0``, a larger
budget) is evaluated beside them, and so is the documented 6 DOF run's
champion (``docs/results/servo6dof``, one-step). ``--committed`` evaluates
the networks already under ``docs/results/closed_loop/`` instead of training
them again (hours on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.common import ROOT, markdown_table
from bench.search_study import METHODS
from eant_torch.tasks.baselines import NetworkController, closed_loop, conditions_task, controller_table
from eant_torch.genome.linear import INPUT, NEURON, Genome
from eant_torch.genome.compiler import compile_genome
from eant_torch.genome.initial import Layered
from eant_torch.tasks.servo import IO_SIZES, TASK_NAMES

OUT = ROOT / "docs" / "results" / "closed_loop"
RUNS = ROOT / "outputs" / "closed_loop"
STEPS = 10
# two evolution budgets, the same for every objective: cmaes_few at a reduced size, and the budget of the
# README's one-step run (population 10, 8 generations, CMA-ES capped at 1,000, selection as it ran)
SMALL = ["+experiment=cmaes_few", "population=10", "generations=4", "exploitation.max_generations=500"]
LONGER = ["+experiment=cmaes_few", "population=10", "generations=8", "exploitation.max_generations=1000",
          "selection=legacy"]
CLOSED_LOOP = ["task.objective=closed_loop", "task.steps=5"]
# the closed-loop objective with the first step weighted in (task.one_step_weight), grown by eant_plus with
# the settings these networks were grown with (two new neurons per step, no halving, a window of 100 generations)
WEIGHTED = [*METHODS["eant_plus_2n_w100_all"], "max_fevals=1000000", *CLOSED_LOOP, "task.one_step_weight=0.5"]
NETWORKS = {
    "servo3dof_one_step_ideal": [*SMALL, "task=servo3dof"],
    "servo3dof_closed_loop_ideal": [*SMALL, "task=servo3dof", *CLOSED_LOOP],
    "servo3dof_one_step_real": [*SMALL, "task=servo3dof_real"],
    "servo3dof_closed_loop_real": [*SMALL, "task=servo3dof_real", *CLOSED_LOOP],
    "servo3dof_closed_loop_ideal_longer": [*LONGER, "task=servo3dof", *CLOSED_LOOP],
    "servo3dof_closed_loop_real_longer": [*LONGER, "task=servo3dof_real", *CLOSED_LOOP],
    "servo3dof_closed_loop_weighted_ideal": [*WEIGHTED, "task=servo3dof"],
    "servo3dof_closed_loop_weighted_real": [*WEIGHTED, "task=servo3dof_real"],
}
COPIED = ("best.json", "run.json", "config.yaml", "history.jsonl")
SERVO6DOF_RUN = ROOT / "docs" / "results" / "servo6dof"
# networks tuned for the closed loop by re-optimising the weights of another network (its structure kept) with
# CMA-ES, in this order (a later one may start from an earlier one's result): the 6 DOF one-step champion for the
# weighted objective under realistic conditions on a fixed sample of 4,096 training moves in float32, then for
# eq. (1) averaged over 10 steps; the 3 DOF weighted realistic network likewise for 10 steps
CLOSED_LOOP_6DOF = ["--task", "servo6dof_real", "--seeds", "1", "--max-fevals", "150000", "--train-cases", "4096",
                    "--task-option", "objective=closed_loop", "--task-option", "dtype=float32"]
LOG_OPTIONS = ["--task-option", "objective=closed_loop_log", "--task-option", "steps=10", "--task-option",
               "dtype=float32", "--task-option", "loop=fused"]
LOG_6DOF = ["--task", "servo6dof_real", "--seeds", "1", "--max-fevals", "200000", "--train-cases", "8192",
            *LOG_OPTIONS]
TUNED: dict[str, tuple[Path, list[str]]] = {
    "servo6dof_closed_loop_weighted_real": (SERVO6DOF_RUN / "best.json", [
        *CLOSED_LOOP_6DOF, "--sigma0", "0.05", "--task-option", "steps=5", "--task-option", "one_step_weight=0.5"]),
    "servo6dof_closed_loop_real_k10": (OUT / "servo6dof_closed_loop_weighted_real" / "best.json", [
        *CLOSED_LOOP_6DOF, "--sigma0", "0.02", "--task-option", "steps=10"]),
    "servo3dof_closed_loop_real_k10": (OUT / "servo3dof_closed_loop_weighted_real" / "best.json", [
        "--task", "servo3dof_real", "--seeds", "1", "--max-fevals", "300000", "--sigma0", "0.02",
        "--task-option", "objective=closed_loop", "--task-option", "steps=10"]),
    # the networks a roboticist is offered: the mean log error over 10 steps (closed_loop_log) in the fused loop
    "servo6dof_real": (OUT / "servo6dof_closed_loop_real_k10" / "best.json", [*LOG_6DOF, "--sigma0", "0.01"]),
    "servo6dof_real_plain_objective": (OUT / "servo6dof_closed_loop_real_k10" / "best.json", [  # its control
        *LOG_6DOF, "--sigma0", "0.01", "--task-option", "objective=closed_loop"]),
    "servo6dof_real_grown200": (OUT / "servo6dof_real" / "best.json", [  # grown by the paper's mutation
        *LOG_6DOF, "--sigma0", "0.01", "--grow-to", "200"]),
    "servo6dof_hard_paper_inputs": (OUT / "servo6dof_real" / "best.json", [
        *LOG_6DOF, "--sigma0", "0.02", "--task-option", "split=hard_train"]),
    "servo3dof_real_paper_inputs": (OUT / "servo3dof_closed_loop_real_k10" / "best.json", [
        "--task", "servo3dof_real", "--seeds", "1", "--max-fevals", "300000", "--sigma0", "0.01", *LOG_OPTIONS]),
}
# fixed-network controls: a layer of tanh neurons added to a network of TUNED (silent at the start, so both start
# from the same controller), its weights re-optimised with the same arguments and budget; or (base None) the
# fixed layered network from zero weights, trained by the same CMA-ES on the same objective and conditions
CONTROLS: dict[str, tuple[str | None, int, list[str]]] = {
    "servo6dof_real_fixed16": ("servo6dof_real", 16, [*LOG_6DOF, "--sigma0", "0.01"]),
    "servo3dof_real_fixed16": (None, 16, ["--task", "servo3dof_real", "--seeds", "1", "--max-fevals", "450000",
                                          "--sigma0", "0.5", *LOG_OPTIONS]),
}
# networks evolved elsewhere, evaluated beside them: the README's one-step run (8 generations, population 10)
# and the documented 6 DOF run
EXISTING = {"servo3dof_one_step_ideal_readme_run": ROOT / "docs" / "results" / "paper_3dof" / "cmaes_few_seed0",
            "servo6dof_one_step_ideal_documented_run": SERVO6DOF_RUN}


def train(name: str, overrides: list[str], workers: int) -> Path:
    run_dir = RUNS / name
    executor = ["executor=process", f"executor.workers={workers}"] if workers > 1 else []
    command = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run_dir}", *overrides,
               *executor, "progress=false", "export=false"]
    print(" ".join(command[1:]), flush=True)
    subprocess.run(command, cwd=ROOT, check=True)
    target = OUT / name
    target.mkdir(parents=True, exist_ok=True)
    for file in COPIED:
        shutil.copy2(run_dir / file, target / file)
    return target / "best.json"


def tune(name: str, source: Path, arguments: list[str]) -> Path:
    """``eant_torch.cli.reoptimise`` of ``source`` into ``outputs/closed_loop/<name>`` unless done; results to the docs."""
    run_dir = RUNS / name
    if not (run_dir / "best.json").exists():
        command = [sys.executable, "-m", "eant_torch.cli.reoptimise", str(source), *arguments, "--out", str(run_dir)]
        print(" ".join(command[1:]), flush=True)
        subprocess.run(command, cwd=ROOT, check=True)
    target = OUT / name
    target.mkdir(parents=True, exist_ok=True)
    for file in ("best.json", "curves.json", "fitness_vs_fevals.png"):
        shutil.copy2(run_dir / file, target / file)
    return target / "best.json"


def with_hidden_layer(linear: Genome, hidden: int) -> Genome:
    """``linear`` (outputs reading the inputs only) with a fully connected layer of ``hidden`` tanh neurons
    (:class:`~eant_torch.genome.initial.Layered`) whose weights are 0: it computes what ``linear`` computes."""
    if linear.n_hidden or np.any((linear.kind != NEURON) & (linear.kind != INPUT)):
        raise ValueError("with_hidden_layer needs a network whose outputs read the inputs only")
    neurons, inputs = np.flatnonzero(linear.kind == NEURON), np.flatnonzero(linear.kind == INPUT)
    reader = linear.parents()
    neuron_weight = {int(linear.ref[g]): linear.weights[g] for g in neurons}  # an output's own weight
    input_weight = {(int(linear.ref[reader[g]]), int(linear.ref[g])): linear.weights[g] for g in inputs}
    layered = Layered(hidden=hidden, direct=True).build(n_inputs=linear.n_inputs, n_outputs=linear.n_outputs)
    parent = layered.parents()
    weights = layered.weights.copy()
    for g, kind in enumerate(layered.kind):
        if kind == NEURON:
            weights[g] = neuron_weight.get(int(layered.ref[g]), weights[g])
        elif kind == INPUT:  # an output's direct input keeps its weight; a hidden neuron's stays 0
            weights[g] = input_weight.get((int(layered.ref[parent[g]]), int(layered.ref[g])), weights[g])
    return layered.with_weights(weights)


def task_of(name: str) -> str:
    """The task a network is for: the first part of its name."""
    return name.split("_", 1)[0]


def network_rows(name: str, genome: Genome, conditions: str) -> dict[str, Any]:
    task = conditions_task(task_of(name), split="test", conditions=conditions)
    net = compile_genome(genome)
    weights = torch.tensor(genome.weights, dtype=torch.float32)[None]
    with torch.inference_mode():
        one_step = float(task.evaluate(net, weights)[0])
    result = asdict(closed_loop(task, NetworkController(net=net), steps=STEPS))
    return {"task": task_of(name), "split": "test", "conditions": conditions, "controller": f"network: {name}",
            "alpha": None, "one_step": one_step, **result}


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["task"], r["conditions"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.5), squeeze=False)
    for ax, (task, conditions) in zip(axes[0], panels):
        for row in (r for r in rows if (r["task"], r["conditions"]) == (task, conditions)):
            if row["controller"] == "no_move":
                continue
            rms = [-f for f in row["fitness"]]
            network = row["controller"].startswith("network")
            ax.semilogy(range(len(rms)), rms, lw=2.2 if network else 1.0, ls="-" if network else "--",
                        label=row["controller"].removeprefix("network: "))
        ax.set_ylim(bottom=1e-5)  # below this every converging controller is at float resolution
        ax.set_title(f"{task}, {conditions} conditions (test split)")
        ax.set_xlabel("look-and-move step")
        ax.set_ylabel("RMS image error incl. badness (mm)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(rows: list[dict[str, Any]]) -> str:
    def pct(v: float) -> str:
        return f"{100 * v:.1f} %"

    return markdown_table(
        ["task", "conditions", "controller", "one-step test", f"success in {STEPS}", "mean steps",
         "median final RMS (mm)", "95th pct final RMS (mm)", "badness"],
        [[r["task"], r["conditions"], r["controller"], f"{r['one_step']:.4f}", pct(r["success_rate"]),
          "-" if r["mean_steps"] is None else f"{r['mean_steps']:.2f}", f"{r['median_final_rms']:.4f}",
          f"{r['p95_final_rms']:.4f}", pct(r["bad_rate"])] for r in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--committed", action="store_true",
                        help="evaluate the networks committed under docs/results/closed_loop/ instead of training "
                             "(those not there yet are trained)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    def committed(name: str) -> Path | None:
        path = OUT / name / "best.json"
        return path if args.committed and path.exists() else None

    genomes = {name: Genome.load(committed(name) or train(name, overrides, args.workers))
               for name, overrides in NETWORKS.items()}
    for name, (source, arguments) in TUNED.items():  # in order: a source may be an earlier one's result
        genomes[name] = Genome.load(committed(name) or tune(name, source, arguments))
    for name, (base, hidden, arguments) in CONTROLS.items():
        start = RUNS / f"{name}_start.json"
        if not committed(name):
            RUNS.mkdir(parents=True, exist_ok=True)
            n_inputs, n_outputs = IO_SIZES[TASK_NAMES[task_of(name)]]
            (Layered(hidden=hidden, direct=True).build(n_inputs=n_inputs, n_outputs=n_outputs)
             if base is None else with_hidden_layer(genomes[base], hidden)).save(start)
        genomes[name] = Genome.load(committed(name) or tune(name, start, arguments))
    genomes.update({name: Genome.load(run / "best.json") for name, run in EXISTING.items()})
    rows: list[dict[str, Any]] = []
    for task in ("servo3dof", "servo6dof"):
        for conditions in ("ideal", "real"):
            rows += [network_rows(name, genome, conditions) for name, genome in genomes.items()
                     if task_of(name) == task]
            rows += controller_table(task, split="test", conditions=conditions, steps=STEPS)
            print(f"{task}, {conditions}: done", flush=True)
    OUT.mkdir(parents=True, exist_ok=True)
    command = "python -m bench.closed_loop_study" + (f" --workers {args.workers}" if args.workers > 1 else "")
    command += " --committed" * args.committed
    tuned = {name: [str(source.relative_to(ROOT)), *arguments] for name, (source, arguments) in TUNED.items()}
    tuned.update({name: [f"a layer of {hidden} tanh neurons beside direct connections, from zero weights"
                         if base is None else f"{base} with a layer of {hidden} tanh neurons", *arguments]
                  for name, (base, hidden, arguments) in CONTROLS.items()})
    (OUT / "results.json").write_text(json.dumps({"command": command, "networks": NETWORKS, "tuned": tuned,
                                                  "rows": rows}, indent=1) + "\n")
    plot(rows, OUT / "rms_per_step.png")
    text = ["# Closed loop: evolved networks against the practitioners' controllers", "",
            f"Command: `{command}`", "", __doc__.split("\n\n", 1)[1].strip(), "",
            "Each network's overrides are in `results.json` (`networks`): the small budget is "
            f"`{' '.join(SMALL)}`, `_longer` networks had `{' '.join(LONGER)}` (the README one-step run's); the "
            "closed-loop objective is eq. (1) averaged over 5 look-and-move steps (`_weighted`: with the first step "
            "weighted in at one half, `task.one_step_weight=0.5`). The tuned networks (`tuned` in `results.json`: "
            "`python -m eant_torch.cli.reoptimise` arguments, each network's `curves.json` beside its `best.json`) "
            "keep their source's structure and re-optimise its weights for the closed loop; `_k10`: eq. (1) "
            "averaged over 10 steps. Success: final RMS marker error below 0.02 mm after at most "
            f"{STEPS} steps and no badness on the way.", "", table(rows), "",
            "![RMS error per step](rms_per_step.png)", ""]
    (OUT / "results.md").write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
