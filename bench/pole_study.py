"""Evaluations to solve pole balancing over many seeds (docs/results/pole.md).

``python bench/pole_study.py --task double_pole_nv --seeds 0-9 [--experiment pole] [override ...]``
runs ``train.py +experiment=<experiment> task=<task> seed=<s>`` once per seed, one
after another, each under a wall limit (``--timeout``; a run cut off, or one
that ends unsolved, counts as a failure), and writes per-seed rows and a
summary to ``docs/results/pole/<task>.json``. For each solved run: the
evaluations up to and including the solving one (``fevals_at_solve``, as a
serial run counts them: the literature's measure), all the loop's evaluations
to the end of the solving generation (``fevals``, the jobs run beside the
solver's included), generations, the solving member's network size and its
generalisation score (of 625 starts). ``--merge A.json B.json`` combines the
rows of earlier invocations (e.g. two halves run side by side).

``--restarts K`` restarts an unsolved run (a fresh run, seed ``100 * seed + k``
for attempt ``k``) up to ``K`` attempts in all, as one restarts a fixed-network
CMA-ES that stopped without solving: the seed's count is every evaluation of
its failed attempts plus the solving attempt's ``fevals_at_solve``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from eant_torch.search.exploration import Member  # noqa: E402
from eant_torch.genome.compiler import compile_genome  # noqa: E402
from eant_torch.tasks.pole import PoleTask  # noqa: E402


def seeds(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,5"`` -> seed list."""
    if "-" in text:
        low, high = (int(v) for v in text.split("-"))
        return list(range(low, high + 1))
    return [int(v) for v in text.split(",")]


def one_run(task: str, seed: int, run_dir: Path, overrides: list[str], timeout: float,
            experiment: str = "pole") -> dict[str, Any]:
    command = [sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run_dir}", f"+experiment={experiment}",
               f"task={task}", f"seed={seed}", "progress=false", "export=false", *overrides]
    start = time.perf_counter()
    try:
        result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        status = "ok" if result.returncode == 0 else f"exit {result.returncode}"
    except subprocess.TimeoutExpired:
        status = "timeout"
    row: dict[str, Any] = {"seed": seed, "status": status, "wall_s": round(time.perf_counter() - start, 1),
                           "solved": False}
    history = run_dir / "history.jsonl"
    if history.exists() and history.read_text().strip():
        lines = [json.loads(line) for line in history.read_text().splitlines()]
        last = lines[-1]
        row.update(generations=last["generation"], fevals=last["fevals"], fevals_at_solve=last.get("fevals_at_solve"))
        if status == "ok" and last["solved_by"] is not None:
            state = json.loads((run_dir / "checkpoint.json").read_text())["state"]
            solver = next(Member.from_dict(m) for m in state["population"] if m["id"] == last["solved_by"])
            pole = PoleTask(variant=task)
            net = compile_genome(solver.genome)
            weights = torch.tensor(solver.genome.weights, dtype=torch.float32)
            row.update(solved=True, generalisation=pole.generalisation_score(net, weights),
                       weights=len(solver.genome), hidden=solver.genome.n_hidden, jumpers=solver.genome.n_jumpers,
                       network=solver.genome.render())
    return row


def restarted(task: str, seed: int, run_dir: Path, overrides: list[str], timeout: float, experiment: str,
              attempts: int) -> dict[str, Any]:
    """``one_run`` again on fresh seeds until one solves (at most ``attempts``), its counts summed."""
    spent, tries = 0, []
    for attempt in range(attempts):
        row = one_run(task, 100 * seed + attempt, run_dir / f"attempt{attempt}", overrides, timeout, experiment)
        tries.append({k: row.get(k) for k in ("seed", "status", "solved", "fevals", "fevals_at_solve", "wall_s")})
        if row["solved"]:
            return {**row, "seed": seed, "attempts": tries, "fevals_at_solve": spent + row["fevals_at_solve"],
                    "fevals": spent + row["fevals"], "wall_s": round(sum(t["wall_s"] for t in tries), 1)}
        spent += row.get("fevals") or 0
    return {"seed": seed, "status": "unsolved", "solved": False, "attempts": tries, "fevals": spent,
            "wall_s": round(sum(t["wall_s"] for t in tries), 1)}


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    solved = [r for r in rows if r["solved"]]
    out: dict[str, Any] = {"runs": len(rows), "solved": len(solved)}
    if len(solved):
        at_solve = np.array([r["fevals_at_solve"] for r in solved], dtype=np.float64)
        generation_end = np.array([r["fevals"] for r in solved], dtype=np.float64)
        out.update(mean=float(at_solve.mean()), median=float(np.median(at_solve)), std=float(at_solve.std(ddof=0)),
                   min=int(at_solve.min()), max=int(at_solve.max()),
                   mean_to_generation_end=float(generation_end.mean()),
                   median_to_generation_end=float(np.median(generation_end)),
                   generalisation_mean=float(np.mean([r["generalisation"] for r in solved])),
                   generalisation_min=int(min(r["generalisation"] for r in solved)),
                   weights_mean=float(np.mean([r["weights"] for r in solved])),
                   hidden_mean=float(np.mean([r["hidden"] for r in solved])),
                   wall_s_mean=float(np.mean([r["wall_s"] for r in solved])))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=("single_pole", "double_pole", "double_pole_nv"))
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--experiment", default="pole", help="conf/experiment/<name>.yaml (pole, eant_plus_pole)")
    parser.add_argument("--timeout", type=float, default=300.0, help="wall limit per run, seconds")
    parser.add_argument("--runs-dir", default=str(ROOT / "outputs" / "pole_study"))
    parser.add_argument("--out", default=None, help="JSON result (default docs/results/pole/<task>.json)")
    parser.add_argument("--merge", nargs="+", default=None, help="combine these result files instead of running")
    parser.add_argument("--resume", action="store_true", help="continue runs whose directories exist")
    parser.add_argument("--restarts", type=int, default=1, help="attempts per seed: an unsolved run is restarted")
    parser.add_argument("overrides", nargs="*", help="extra train.py overrides")
    args = parser.parse_args()
    out = Path(args.out) if args.out else ROOT / "docs" / "results" / "pole" / f"{args.task}.json"
    if args.merge:
        parts = [json.loads(Path(p).read_text()) for p in args.merge]
        rows = sorted((r for part in parts for r in part["rows"]), key=lambda r: r["seed"])
        merged = {"task": args.task, "experiment": parts[0].get("experiment", "pole"),
                  "overrides": parts[0]["overrides"], "timeout_s": parts[0]["timeout_s"],
                  "command": [part["command"] for part in parts], "summary": summary(rows), "rows": rows}
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(merged, indent=1) + "\n")
        print(json.dumps(merged["summary"]))
        return
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    torch.set_num_threads(1)
    existing = [d for s in seeds(args.seeds) if (d := Path(args.runs_dir) / args.task / f"seed{s}").exists()]
    if existing and not args.resume:  # train.py would resume them, mixing earlier runs into the study
        parser.error(f"run directories exist ({', '.join(map(str, existing))}); choose another --runs-dir "
                     "or pass --resume to continue them")
    rows = []
    for seed in seeds(args.seeds):
        run_dir = Path(args.runs_dir) / args.task / f"seed{seed}"
        if args.restarts > 1:
            row = restarted(args.task, seed, run_dir, args.overrides, args.timeout, args.experiment, args.restarts)
        else:
            row = one_run(args.task, seed, run_dir, args.overrides, args.timeout, args.experiment)
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k not in ("network", "attempts")}), flush=True)
    restarts = [f"--restarts {args.restarts}"] if args.restarts > 1 else []
    result = {"task": args.task, "experiment": args.experiment, "overrides": args.overrides,
              "timeout_s": args.timeout, **({"restarts": args.restarts} if restarts else {}),
              "command": " ".join(["python bench/pole_study.py", f"--task {args.task}", f"--seeds {args.seeds}",
                                   f"--experiment {args.experiment}", f"--timeout {args.timeout:g}", *restarts,
                                   *args.overrides]),
              "summary": summary(rows), "rows": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["summary"]))


if __name__ == "__main__":
    main()
