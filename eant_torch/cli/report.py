"""Reports of runs: ``python -m eant_torch.cli.report <run dir or sweep dir>``.

Finds every run (a directory with ``history.jsonl``) under the given path,
groups them by experiment and writes into that path:

- ``fitness.png``: mean best train fitness against exploration generation per
  experiment, the spread across seeds shaded, the no-move and Image Jacobian
  levels as lines (the paper's Figure 9);
- ``train_vs_test.png``: train against test fitness of every network the runs
  made, sorted by train fitness (Figure 8), with the max and mean deviation;
- ``results.md``: a markdown table of the final numbers.
"""

from __future__ import annotations

import io
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from eant_torch.cli import ArgumentParser, fail
from eant_torch.run.checkpoint import RunWriteError, atomic_write_bytes, atomic_write_text

RUN_INFO = "run.json"
HISTORY_KEYS = ("generation", "best_train", "best_test", "best_weights", "best_hidden", "fevals", "wall_seconds")


def find_runs(path: Path) -> list[Path]:
    """Run directories under ``path`` (``path`` itself included), sorted."""
    return sorted(p.parent for p in path.rglob("history.jsonl"))


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file ([] if it does not exist); a damaged line is a ValueError naming it."""
    if not path.exists():
        return []
    rows = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        if line.strip():
            row = _json(line, f"{path}:{number}")
            if not isinstance(row, dict):
                raise ValueError(f"{path}:{number}: not a JSON object")
            rows.append(row)
    return rows


def _json(text: str, where: str) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as error:
        raise ValueError(f"{where}: not valid JSON ({error})") from None


def load_run(run_dir: Path) -> dict[str, Any]:
    info_path = run_dir / RUN_INFO
    info = _json(info_path.read_text(errors="replace"), str(info_path)) if info_path.exists() else {}
    if not isinstance(info, dict):
        raise ValueError(f"{info_path}: not a JSON object")
    history = read_jsonl(run_dir / "history.jsonl")
    for number, row in enumerate(history, start=1):
        missing = [key for key in HISTORY_KEYS if key not in row]
        if missing:
            raise ValueError(f"{run_dir / 'history.jsonl'}:{number}: lacks {', '.join(missing)}")
    return {"dir": run_dir, "experiment": info.get("experiment", run_dir.name), "task": info.get("task"),
            "seed": info.get("seed"), "history": history, "members": read_jsonl(run_dir / "members.jsonl")}


def reference_levels(task: str | None) -> dict[str, float]:
    """No-move and Image Jacobian fitness of the task's training set, when known."""
    if task is None or not task.startswith("servo"):
        return {}
    from eant_torch.tasks.baselines import baseline_levels

    return baseline_levels(task, split="train")


def deviation(members: list[dict[str, Any]]) -> tuple[float, float]:
    """Max and mean |test - train| / |train| in percent."""
    pairs = [(m["fitness"], m["test_fitness"]) for m in members if m.get("test_fitness") is not None]
    if not pairs:
        return float("nan"), float("nan")
    train, test = np.array(pairs).T
    rel = 100 * np.abs(test - train) / np.maximum(np.abs(train), 1e-12)
    return float(rel.max()), float(rel.mean())


def summary_table(groups: dict[str, list[dict[str, Any]]]) -> str:
    lines = ["| experiment | runs | generations | best train (mean ± sd) | its test | weights | hidden | fevals | wall s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, runs in sorted(groups.items()):
        last = [r["history"][-1] for r in runs if r["history"]]
        train = np.array([row["best_train"] for row in last])
        test = [row["best_test"] for row in last if row["best_test"] is not None]
        lines.append(
            f"| {name} | {len(last)} | {int(np.median([row['generation'] for row in last]))} | "
            f"{train.mean():.4f} ± {train.std():.4f} | {np.mean(test):.4f} | "
            f"{np.mean([row['best_weights'] for row in last]):.0f} | {np.mean([row['best_hidden'] for row in last]):.1f} | "
            f"{np.mean([row['fevals'] for row in last]):,.0f} | {np.mean([row['wall_seconds'] for row in last]):,.0f} |"
        )
    return "\n".join(lines)


def write_report(path: Path) -> Path:
    """Write the figures and ``results.md`` for all runs under ``path``; returns the markdown path."""
    runs = [load_run(d) for d in find_runs(path)]
    if not runs:
        raise ValueError(f"no runs (directories with history.jsonl) under {path}")
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for run in runs:
        if run["history"]:
            groups[run["experiment"]].append(run)
    tasks = {r["task"] for r in runs}
    levels = reference_levels(tasks.pop()) if len(tasks) == 1 else {}
    _save_figure(_fitness_figure(groups, levels), path / "fitness.png")
    members = [m for r in runs for m in r["members"]]
    max_dev, mean_dev = deviation(members)
    if members:
        _save_figure(_train_test_figure(members, max_dev, mean_dev), path / "train_vs_test.png")
    text = ["# Results", "", f"Runs under `{path}`: {len(runs)}.", "", summary_table(groups), ""]
    if levels:
        text += ["Reference levels (training set): " + ", ".join(f"{k} {v:.4f}" for k, v in levels.items()), ""]
    if members:
        text += [f"Train vs test fitness of all {len(members)} networks made: max deviation {max_dev:.3f} %, "
                 f"mean deviation {mean_dev:.4f} % (paper: 2.738 % and 0.5527 %).", ""]
    out = path / "results.md"
    atomic_write_text(out, "\n".join(text))
    return out


def _save_figure(figure, path: Path) -> None:
    """``figure`` as a PNG at ``path``, written whole or not at all."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    atomic_write_bytes(path, buffer.getvalue())


def _fitness_figure(groups: dict[str, list[dict[str, Any]]], levels: dict[str, float]):
    from matplotlib.figure import Figure

    figure = Figure(figsize=(7, 4.2))
    ax = figure.add_subplot()
    for name, runs in sorted(groups.items()):
        n = min(len(r["history"]) for r in runs)
        gens = [row["generation"] for row in runs[0]["history"][:n]]
        values = np.array([[row["best_train"] for row in r["history"][:n]] for r in runs])
        line, = ax.plot(gens, values.mean(0), marker="o", ms=3, label=f"{name} ({len(runs)} runs)")
        if len(runs) > 1:
            ax.fill_between(gens, values.min(0), values.max(0), color=line.get_color(), alpha=0.2)
    for name, value in levels.items():
        ax.axhline(value, color="grey", linestyle=":", lw=1)
        ax.text(0, value, f" {name} {value:.3f}", va="bottom", fontsize=8, color="dimgrey")
    ax.set_xlabel("exploration generation")
    ax.set_ylabel("best train fitness")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def _train_test_figure(members: list[dict[str, Any]], max_dev: float, mean_dev: float):
    from matplotlib.figure import Figure

    pairs = sorted((m["fitness"], m["test_fitness"]) for m in members if m.get("test_fitness") is not None)
    train, test = np.array(pairs).T
    figure = Figure(figsize=(7, 4.2))
    ax = figure.add_subplot()
    ax.plot(train, label="train", lw=1.5)
    ax.plot(test, label="test", lw=1, linestyle="--")
    ax.set_xlabel("networks, sorted by train fitness")
    ax.set_ylabel("fitness")
    ax.set_title(f"max deviation {max_dev:.2f} %, mean {mean_dev:.3f} %", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="python -m eant_torch.cli.report", description=__doc__.splitlines()[0])
    parser.add_argument("path", type=Path,
                        help="a run directory (or a file in it, e.g. its best.json) or a directory of runs (Hydra multirun)")
    args = parser.parse_args(argv)
    if args.path.is_file():  # a run's best.json: report that run
        args.path = args.path.parent
    try:
        out = write_report(args.path)
    except (ValueError, OSError) as error:  # a damaged or unreadable run file
        return fail(error)
    except RunWriteError as error:  # a full disk: one line, no partial file
        return fail(error, 1)
    print(out.read_text())
    print(f"written: {out}, {args.path / 'fitness.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
