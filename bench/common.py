"""Shared helpers for benchmarks: machine description, JSON results, markdown tables.

Every benchmark module ``bench/bench_<name>.py`` defines ``main() -> None``
that measures, prints a table and calls :func:`write_result`. ``make bench``
(``python -m bench``) runs them all and then :func:`render_benchmarks_md`
rebuilds ``BENCHMARKS.md`` from ``bench/results/*.json``, so every number
there is one that a benchmark measured.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from eant_torch.genome.linear import Genome

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"


def machine_info() -> dict[str, Any]:
    """What the numbers ran on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "platform": platform.platform(),
        "date": time.strftime("%Y-%m-%d"),
    }


def timeit(fn: Callable[[], Any], *, min_time: float = 0.5, repeats: int = 5) -> float:
    """Best-of-``repeats`` seconds per call, each repeat running for about ``min_time``."""
    fn()  # warm up
    start = time.perf_counter()
    fn()
    once = max(time.perf_counter() - start, 1e-7)
    number = max(1, int(min_time / once))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub markdown table."""
    def cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def load_average(digits: int = 2) -> str:
    """The 1, 5 and 15-minute load averages, ``"1.00, 1.00, 1.08"``: recorded beside a timing."""
    return ", ".join(f"{x:.{digits}f}" for x in os.getloadavg())


def write_result(name: str, *, title: str, command: str, rows: Sequence[Mapping[str, Any]],
                 markdown: str, notes: str = "") -> Path:
    """Write ``bench/results/<name>.json`` (rows, the markdown table, machine, command)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {"name": name, "title": title, "command": command, "machine": machine_info(),
               "rows": list(rows), "markdown": markdown, "notes": notes}
    path.write_text(json.dumps(payload, indent=1) + "\n")
    print(f"\n{title}\n{markdown}\n(written to {path.relative_to(ROOT)})")
    return path


def render_benchmarks_md() -> Path:
    """Rebuild BENCHMARKS.md from every JSON result."""
    parts = ["# Benchmarks", "",
             "Made by `make bench` (`python -m bench`) from `bench/results/*.json`; "
             "every figure is measured, with its baseline in the same run.", ""]
    for path in sorted(RESULTS.glob("*.json")):
        result = json.loads(path.read_text())
        m = result["machine"]
        parts += [f"## {result['title']}", "",
                  f"Command: `{result['command']}`  ",
                  f"Machine: {m['cpu']}, {m['cores']} cores, torch {m['torch']} "
                  f"({m['torch_threads']} threads), Python {m['python']}, {m['date']}", "",
                  result["markdown"], ""]
        if result.get("notes"):
            parts += [result["notes"], ""]
    out = ROOT / "BENCHMARKS.md"
    out.write_text("\n".join(parts))
    return out


def genome_54(*, input_weight: float) -> Genome:
    """Minimal 10 -> 3 linear network (33 genes) plus hidden tanh neurons on outputs 0 and 1 (54 genes).

    Output weights 1, hidden neurons' weights 0.1, the outputs' own input weights ``input_weight``.
    """
    genes: list[dict[str, Any]] = []
    hidden = {0: 10, 1: 9}  # output -> inputs of its hidden neuron
    for j in range(3):
        genes.append({"kind": "neuron", "id": j, "inputs": 10 + (j in hidden), "activation": "linear", "weight": 1.0})
        if j in hidden:
            genes.append({"kind": "neuron", "id": 3 + j, "inputs": hidden[j], "activation": "tanh", "weight": 0.1})
            genes += [{"kind": "input", "input": i, "weight": 0.1} for i in range(hidden[j])]
        genes += [{"kind": "input", "input": i, "weight": input_weight} for i in range(10)]
    return Genome.from_genes(genes, n_inputs=10, n_outputs=3)
