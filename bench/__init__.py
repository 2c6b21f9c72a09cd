"""Benchmarks: each script prints its figures and writes them into docs/benchmarks.md."""
