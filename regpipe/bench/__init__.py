"""Comparative benchmark sweeps: many problems x pipelines x trials, resumable, local or on Dask."""

from regpipe.bench.config import BenchConfig, load_config
from regpipe.bench.runner import run_bench

__all__ = ["BenchConfig", "load_config", "run_bench"]
