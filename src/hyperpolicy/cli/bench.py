"""``hyperpolicy bench``: throughput benchmarks (``env``, ``data``).

Each benchmark module under :mod:`hyperpolicy.bench` adds its own subcommand with
``register(bench_subparsers)``; a module that is not installed yet is skipped.
"""

from __future__ import annotations

import importlib
import importlib.util

BENCH_MODULES = ("hyperpolicy.bench.env", "hyperpolicy.bench.data")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="throughput benchmarks (env, data)",
        description="Throughput benchmarks; results are JSON (+ Markdown/PNG for docs).",
    )
    sub = p.add_subparsers(dest="bench", metavar="BENCHMARK", required=True)
    for name in BENCH_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
