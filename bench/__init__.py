"""Benchmarks: ``make bench`` runs every ``bench/bench_*.py`` and renders BENCHMARKS.md."""
