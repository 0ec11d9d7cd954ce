"""``python -m bench [name ...]``: run the benchmarks, then rebuild BENCHMARKS.md."""

from __future__ import annotations

import os

# As train.py: single-threaded BLAS for pycma, set before numpy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import importlib  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from bench.common import render_benchmarks_md  # noqa: E402


def main(argv: list[str]) -> int:
    available = sorted(p.stem.removeprefix("bench_") for p in Path(__file__).parent.glob("bench_*.py"))
    chosen = argv or available
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        print(f"unknown benchmark(s) {unknown}; available: {available}", file=sys.stderr)
        return 2
    for name in chosen:
        print(f"=== bench_{name} ===", flush=True)
        importlib.import_module(f"bench.bench_{name}").main()
    print(f"\nBENCHMARKS.md rebuilt: {render_benchmarks_md()}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
