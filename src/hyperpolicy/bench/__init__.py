"""Benchmarks behind ``hyperpolicy bench <name>``: each module exposes ``register(bench_subparsers)``."""
