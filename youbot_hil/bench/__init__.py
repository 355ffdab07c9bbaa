"""Benchmarks: each measures the system against a baseline run in the same process or run."""
