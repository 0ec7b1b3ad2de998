"""Shared by the benchmark tests: a benchmark script loaded as a module (imported by name, as
locator_views is in tests/locator)."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def load_benchmark(name: str):
    """``benchmarks/<name>.py`` as a module, the environment left as it was (the scripts pin
    thread counts in os.environ for their workers when imported)."""
    env = dict(os.environ)
    spec = importlib.util.spec_from_file_location(f"{name}_benchmark", BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    finally:
        os.environ.clear()
        os.environ.update(env)
    return mod
