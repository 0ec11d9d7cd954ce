"""Where a run's fitness evaluations go, from its own records.

``python -m bench.budget_analysis RUN_DIR [RUN_DIR ...] [--out docs/results/search/budget.md]``
reads each run's ``members.jsonl`` (one line per kept CMA-ES result) and
``history.jsonl`` and splits the evaluations of the kept results into:

* **unchanged copies**: offspring without a structural change (weights re-optimised);
* **structures no better than their parent**: a structural mutation whose
  best kept result did not beat the parent's fitness;
* **near-duplicate results**: a job's second kept result whose fitness equals
  its first within 1e-6 (relative): the same optimum found twice;
* **after the last improvement**: CMA-ES generations of a kept run after its
  best generation (``(generations - best_generation) x popsize``), spent
  waiting for a stop criterion.

The categories overlap (a run can be a duplicate and mostly spent after its
best); each share is of the kept results' evaluations. The runs a job did not
keep are in ``history.jsonl``'s totals only: "not kept" is that difference.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from bench.common import ROOT, markdown_table

TOLERANCE = 1e-6


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def analyse(run_dir: Path) -> dict[str, Any]:
    members = read_jsonl(run_dir / "members.jsonl")
    history = read_jsonl(run_dir / "history.jsonl")
    by_id = {m["id"]: m for m in members}
    jobs: dict[tuple[int, Any, str], list[dict[str, Any]]] = defaultdict(list)
    for m in members:
        jobs[(m["born"], m["parent"], m["origin"])].append(m)
    kept = sum(m["fevals"] for m in members)
    copies = worse = duplicates = after_best = 0
    structural, structural_better, structural_gain = 0, 0, 0
    for (born, parent, origin), results in jobs.items():
        job_fevals = sum(r["fevals"] for r in results)
        if parent is not None and origin == "copy":
            copies += job_fevals
        elif parent is not None:
            structural += 1
            best, before = max(r["fitness"] for r in results), by_id[parent]["fitness"]
            if best <= before:
                worse += job_fevals
            else:
                structural_better += 1
                structural_gain += best - before >= 0.01 * abs(before)
        ranked = sorted(results, key=lambda r: -r["fitness"])
        for first, second in zip(ranked, ranked[1:]):
            if abs(first["fitness"] - second["fitness"]) <= TOLERANCE * abs(first["fitness"]):
                duplicates += second["fevals"]
        for r in results:
            stats = r["stats"]
            if "best_generation" in stats and "popsize" in stats:
                after_best += (stats["generations"] - stats["best_generation"]) * stats["popsize"]
    total = history[-1]["fevals"]
    return {"run": str(run_dir.relative_to(ROOT)) if run_dir.is_relative_to(ROOT) else str(run_dir),
            "generations": history[-1]["generation"], "fevals": total, "kept_fevals": kept,
            "not_kept": total - kept, "copies": copies, "worse_structures": worse, "duplicates": duplicates,
            "after_best": after_best, "structural_jobs": structural, "structural_jobs_better": structural_better,
            "structural_jobs_gain_1pct": structural_gain,
            "best_train": history[-1]["best_train"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "search" / "budget.md")
    args = parser.parse_args()
    rows = [analyse(run.resolve()) for run in args.runs]

    def share(row: dict[str, Any], key: str) -> str:
        return f"{100 * row[key] / row['kept_fevals']:.0f} %"

    table = markdown_table(
        ["run", "generations", "fevals", "not kept (of all)", "unchanged copies", "structures no better",
         "near-duplicates", "after the last improvement", "structural jobs better than parent (by 1 %)",
         "best train"],
        [[r["run"], r["generations"], f"{r['fevals']:,}", f"{100 * r['not_kept'] / r['fevals']:.0f} %",
          share(r, "copies"), share(r, "worse_structures"), share(r, "duplicates"), share(r, "after_best"),
          f"{r['structural_jobs_better']} ({r['structural_jobs_gain_1pct']}) of {r['structural_jobs']}",
          f"{r['best_train']:.4f}"] for r in rows])
    command = "python -m bench.budget_analysis " + " ".join(r["run"] for r in rows)
    text = ["# Where the evaluations go", "", f"Command: `{command}`", "", __doc__.split("\n\n", 1)[1].strip(),
            "", table, ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(text))
    args.out.with_suffix(".json").write_text(json.dumps({"command": command, "rows": rows}, indent=1) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
