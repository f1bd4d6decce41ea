"""Benchmark scripts (not timed tests): each prints its table and writes a BENCHMARKS.md section."""
