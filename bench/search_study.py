"""Structural search against hand-picked networks at equal budgets (docs/results/search/).

``python -m bench.search_study run [--seeds 0-2] [--workers 2]`` trains every
method of :data:`METHODS` on servo3dof for ``MAX_FEVALS`` fitness evaluations
per seed with ``train.py`` (the real entry point; ``outputs/search/<method>_seed<s>/``,
a finished run is skipped, an interrupted one resumed from its checkpoint) and copies each run's
artefacts to ``docs/results/search/<method>_seed<s>/``.
``python -m bench.search_study report`` reads those copies and writes
``results.md``, ``results.json`` and ``fitness_vs_fevals.png`` there: for every
method and budget in :data:`BUDGETS`, the test fitness (eq. 1 on the test split)
of the run's champion (the best training-fitness network; with ``champion=validation``
the best on the validation split) at the end of the last generation that ended within
the budget, per seed, and their mean; where a run of that method and seed with
that budget exists (``run --max-fevals B``: ``<method>_seed<s>_max<B>``), its
final result instead (a fixed network's single generation outlasts 0.5 M
evaluations: with ``max_fevals`` its CMA-ES run stops at the budget and
delivers its best so far).

The fixed networks are the approach the paper argues against (Igel 2003): CMA-ES
on a fully connected network with one hidden layer of 5 or 10 tanh neurons and
direct input-output connections, no structural mutation, a single CMA-ES run at
cmaes_few's settings (sigma0 0.5, pycma's default population) restarted from its
best whenever its stop criteria fire, until the budget is spent; no generation cap
(cmaes_few's 10,000 stopped a fixed network's first run while it was still improving).
NEAT is neat-python's, with its standard settings, through the same fitness (docs/neat.md).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.common import ROOT, markdown_table
from eant_torch.genome.linear import Genome

OUT = ROOT / "docs" / "results" / "search"
RUNS = ROOT / "outputs" / "search"
MAX_FEVALS = 3_000_000
BUDGETS = (500_000, 1_000_000, 3_000_000)
SLACK = 1.01  # a generation that ends within 1 % past a budget counts for it (the run's last one ends past it)
FIXED = ["population=1", "generations=100000", "exploitation.runs=1", "exploitation.keep=1",
         "exploitation.max_generations=100000000"]
# the earlier eant_plus settings, each champion the train-best member
# eight new neurons per step (eant_plus before it grew ten at a time)
EIGHT = ["+experiment=eant_plus", "mutation.new_neurons=8", "champion=null"]
# ... the paper's parents for a new neuron (any neuron) and its jumper operators
PAPER_PARENTS = ["+experiment=eant_plus", "champion=null", "mutation.into_outputs=false", "mutation.p_add_forward=1.0",
                 "mutation.p_remove_forward=0.5"]
TWO_NEURONS = [*PAPER_PARENTS, "mutation.new_neurons=2"]  # ... two new neurons per step
WINDOW_100 = ["exploitation.window=100", "exploitation.max_generations=10000"]  # cmaes_few's cap
METHODS = {
    "eant_plus": ["+experiment=eant_plus"],
    "eant_plus_10n": ["+experiment=eant_plus", "champion=null"],  # its champion the train-best member
    "eant_plus_8h": EIGHT,
    "eant_plus_pop1": [*EIGHT, "population=1"],  # one member: each generation grows the best
    "eant_plus_fill": [*EIGHT, "offspring=6"],  # six offspring from the first generation on
    "eant_plus_8n": [*PAPER_PARENTS, "mutation.new_neurons=8"],  # eight per step, into any neuron, and jumpers
    "eant_plus_4n": [*PAPER_PARENTS, "mutation.new_neurons=4"],  # ... four (an earlier eant_plus setting)
    "eant_plus_2n": TWO_NEURONS,
    # ... and a run stops after 100 generations without a gain, at most 10,000
    "eant_plus_2n_w100": [*TWO_NEURONS, *WINDOW_100],
    # ... and without successive halving: every offspring's run goes to its stop
    "eant_plus_2n_w100_all": [*TWO_NEURONS, *WINDOW_100, "halving=null"],
    "cmaes_few": ["+experiment=cmaes_few"],
    "fixed5": ["+experiment=cmaes_fixed5", *FIXED],
    "fixed10": ["+experiment=cmaes_fixed10", *FIXED],
    "neat": ["+experiment=neat"],  # neat-python's NEAT through the same fitness (docs/neat.md); serial only
}
COPIED = ("config.yaml", "run.json", "history.jsonl", "members.jsonl", "best.json")


def seed_list(text: str) -> list[int]:
    """``"0-2"`` or ``"0,3"`` -> seeds."""
    if "-" in text:
        low, high = (int(v) for v in text.split("-"))
        return list(range(low, high + 1))
    return [int(v) for v in text.split(",")]


def train(method: str, seed: int, workers: int, max_fevals: int = MAX_FEVALS) -> None:
    name = f"{method}_seed{seed}" + ("" if max_fevals == MAX_FEVALS else f"_max{max_fevals}")
    run_dir = RUNS / name
    done = run_dir / "study_done"  # written once train.py has returned successfully
    if not done.exists():
        resume = [f"resume={run_dir}"] if (run_dir / "checkpoint.json").exists() else []
        executor = ["executor=process", f"executor.workers={workers}"] if workers > 1 and method != "neat" else []
        command = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run_dir}", *METHODS[method],
                   "task=servo3dof", f"seed={seed}", f"max_fevals={max_fevals}", *executor, "progress=false",
                   "export=false", *resume]
        print(" ".join(command[1:]), flush=True)
        subprocess.run(command, cwd=ROOT, check=True)
        done.touch()
    target = OUT / name
    target.mkdir(parents=True, exist_ok=True)
    for file in COPIED:
        shutil.copy2(run_dir / file, target / file)


def at_budget(history: list[dict[str, Any]], budget: int) -> dict[str, Any] | None:
    """The last generation that ended within ``budget`` evaluations (with :data:`SLACK`)."""
    within = [row for row in history if row["fevals"] <= budget * SLACK]
    return within[-1] if within else None


def champion(row: dict[str, Any]) -> tuple[float, float]:
    """(train, test) fitness of a history row's champion (rows before champion=validation: the train-best)."""
    return row.get("champion_train", row["best_train"]), row.get("champion_test", row["best_test"])


def final_size(run: Path) -> dict[str, int]:
    """Weights and hidden neurons of the run's champion (``best.json``)."""
    genome = Genome.load(run / "best.json")
    return {"weights": len(genome), "hidden": genome.n_hidden}


def collect() -> dict[str, Any]:
    results: dict[str, Any] = {}
    for method in METHODS:
        runs = sorted(p for p in OUT.glob(f"{method}_seed*/history.jsonl") if "_max" not in p.parent.name)
        per_seed = []
        for path in runs:
            history = [json.loads(line) for line in path.read_text().splitlines()]
            row = {"seed": int(path.parent.name.rsplit("seed", 1)[1]), "wall_s": history[-1]["wall_seconds"],
                   "fevals": history[-1]["fevals"], **final_size(path.parent),
                   "curve": [[h["fevals"], *champion(h)] for h in history]}
            for budget in BUDGETS:
                own = path.parent.with_name(f"{path.parent.name}_max{budget}") / "history.jsonl"
                hit = (json.loads(own.read_text().splitlines()[-1]) if own.exists()  # a run with that budget
                       else at_budget(history, budget))
                row[str(budget)] = None if hit is None else dict(zip(("train", "test"), champion(hit)))
            per_seed.append(row)
        if per_seed:
            results[method] = per_seed
    return results


def mean_test(rows: list[dict[str, Any]], budget: int) -> float | None:
    values = [r[str(budget)]["test"] for r in rows if r[str(budget)] is not None]
    return sum(values) / len(values) if len(values) == len(rows) else None


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    for ax in axes:
        for index, (method, rows) in enumerate(results.items()):
            for k, row in enumerate(rows):
                fevals = [c[0] for c in row["curve"]]
                test = [-c[2] for c in row["curve"]]
                ax.step(fevals, test, where="post", color=f"C{index}", alpha=0.8, label=method if k == 0 else None)
                for budget in BUDGETS:  # the table's values (for a fixed network, its run with that budget)
                    if row[str(budget)] is not None:
                        ax.plot([budget], [-row[str(budget)]["test"]], "o", color=f"C{index}", markersize=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("fitness evaluations")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("test error, -fitness (eq. 1), of the best network so far")
    axes[0].set_title("every method, one line per seed\n(dots: the best network delivered within 0.5, 1 and 3 M)",
                      fontsize=10)
    axes[0].legend()
    zoom = axes[1]  # where the growing and the fixed networks compete
    zoom.set_xlim(1e5, 3.5e6)
    zoom.set_ylim(0.0635, 0.0700)
    zoom.set_yscale("linear")
    zoom.set_title("the same, zoomed in on the best networks", fontsize=10)
    fig.suptitle("servo3dof: growing (EANT) against hand-picked fixed networks", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def report() -> None:
    results = collect()
    header = ["method", "seeds", *[f"test @ {b / 1e6:g} M (mean)" for b in BUDGETS],
              *[f"per seed @ {b / 1e6:g} M" for b in BUDGETS], "final size (weights / hidden)", "wall s (mean)"]
    rows = []
    for method, per_seed in results.items():
        cells = [method, len(per_seed)]
        for budget in BUDGETS:
            mean = mean_test(per_seed, budget)
            cells.append("-" if mean is None else f"{mean:.4f}")
        for budget in BUDGETS:
            cells.append(" ".join("-" if r[str(budget)] is None else f"{r[str(budget)]['test']:.4f}"
                                  for r in per_seed))
        cells.append(", ".join(f"{r['weights']}/{r['hidden']}" for r in per_seed))
        cells.append(round(sum(r["wall_s"] for r in per_seed) / len(per_seed)))
        rows.append(cells)
    (OUT / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    plot(results, OUT / "fitness_vs_fevals.png")
    text = markdown_table(header, rows)
    (OUT / "results.md").write_text(
        "# Structural search against fixed networks at equal budgets\n\n"
        "Command: `python -m bench.search_study run --seeds 0-2 --workers 2 && python -m bench.search_study report`"
        "\n\n" + __doc__.split("\n\n", 1)[1].strip() + "\n\nWall times are of 2-core runs with other jobs beside "
        "them (load average 3-5): compare evaluations, not seconds.\n\n" + text
        + "\n\n![test error against evaluations](fitness_vs_fevals.png)\n")
    print(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.search_study", description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("run", "report"))
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of the methods")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-fevals", type=int, default=MAX_FEVALS,
                        help="a smaller budget: runs into <method>_seed<s>_max<budget>, which the report uses "
                             "for that budget (for methods whose first generation outlasts it)")
    args = parser.parse_args(argv)
    if args.command == "report":
        report()
        return 0
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        parser.error(f"unknown methods {unknown}; choose from {sorted(METHODS)}")
    for seed in seed_list(args.seeds):
        for method in methods:
            train(method, seed, args.workers, args.max_fevals)
    return 0


if __name__ == "__main__":
    sys.exit(main())
