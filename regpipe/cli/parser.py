"""The command line's arguments: every command's flags, the argument types, and argparse's complaints as one line.

Nothing here imports regpipe.bench up front: `regpipe run` loads none of it.  The one rule taken from the bench
(the time limit's, for ``bench --time-limit``) is imported when that flag is parsed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from regpipe.errors import RegpipeError
from regpipe.kit.validators import is_finite_positive
from regpipe.metrics import SUCCESS_ROTATION_DEG, SUCCESS_TRANSLATION_REL
from regpipe.defaults import DEFAULT_INDEX, DEFAULT_REGISTRAR, DEFAULT_SAMPLER


class UsageError(RegpipeError):
    """Bad command-line usage (argparse's complaints, as one line)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit status 2, like every other user error
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def count(minimum: int):
    """argparse type: an integer of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, a number > 0, got {text!r}") from None
    if not is_finite_positive(value):
        raise argparse.ArgumentTypeError(f"expected seconds, a finite number > 0, got {text!r}")
    return value


def time_limit(text: str) -> float:
    """argparse type: seconds per task, checked as bench.time_limit_s is."""
    from regpipe.bench.config import _time_limit as reason_of  # one rule for the config key and the flag

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    reason = reason_of(value)
    if reason:
        raise argparse.ArgumentTypeError(f"{reason}, got {text}")
    return value


def threshold(text: str) -> float:
    """argparse type: a success threshold, > 0 and finite like bench.success's keys."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not is_finite_positive(value):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


WIDE_HELP = ("show every column of the table at full width, however wide the terminal (by default a table fits "
             "it: cells wrap, and columns of lower priority are left out, as said under the table)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="regpipe", description="Compose and compare point-cloud registration pipelines.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND",
                                help="what to do (`regpipe COMMAND --help` tells more)")

    plugins = sub.add_parser("plugins", help="list every component and the plugin that provides it")
    plugins.add_argument("--json", action="store_true",
                         help="print every component (parameters, distribution, version) and every broken plugin "
                              "as one JSON list instead of tables")
    plugins.add_argument("--kind", choices=("sampler", "index", "registrar"), default=None,
                         help="only components of this kind")
    plugins.add_argument("--dist", default=None, metavar="DIST",
                         help="only what this distribution provides (regpipe for the built-ins; as pip compares "
                              "names: case, - and _ alike)")
    plugins.add_argument("--wide", action="store_true", help=WIDE_HELP)

    ds = sub.add_parser("datasets", help="list named datasets, or fetch one")
    ds.add_argument("--json", action="store_true",
                    help="print the list (or, with fetch, the name and path) as JSON instead of a table")
    ds.add_argument("--wide", action="store_true", help=WIDE_HELP)
    ds_sub = ds.add_subparsers(dest="action", parser_class=_Parser, metavar="ACTION",
                               help="fetch NAME; without one, list the datasets")
    fetch = ds_sub.add_parser("fetch", help="download a dataset into the cache (checksum verified)")
    fetch.add_argument("name", help="the dataset's name, as `regpipe datasets` lists it (e.g. stanford-dragon)")

    sample = sub.add_parser("sample", help="resample one cloud")
    sample.add_argument("input", help="cloud file or dataset:NAME")
    sample.add_argument("--sampler", required=True, help="sampler spec, e.g. 'voxel(size=0.002)'")
    sample.add_argument("--output", required=True, type=Path, help="cloud file to write (.ply, .pcd, .las/.laz, .npy, .xyz/.txt/.csv/.pts text)")
    sample.add_argument("--seed", type=count(0), default=0,
                        help="seed of the sampler's random choices (an integer >= 0; default: 0)")
    sample.add_argument("--json", action="store_true",
                        help="print the point counts, seconds and output path as one JSON object")

    bench = sub.add_parser("bench", help="run a comparative sweep from a TOML config (resumable)")
    bench.add_argument("config", type=Path, help="TOML file (see docs/benchmarks.md)")
    bench.add_argument("--out", type=Path, required=True, help="results folder; rerunning resumes it")
    bench.add_argument("--executor", choices=("local", "dask"), default="local",
                       help="where tasks run: local worker processes, or a Dask cluster (--scheduler, else a "
                            "LocalCluster); default: local")
    bench.add_argument("--workers", type=count(1), default=None, help="worker processes (default: all cores)")
    bench.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a LocalCluster)")
    bench.add_argument("--trials", type=count(1), default=None,
                       help="override bench.trials (seeds depend on the trial number, so a later, larger run "
                            "in the same folder adds trials)")
    bench.add_argument("--time-limit", type=time_limit, default=None, metavar="S",
                       help="override bench.time_limit_s (seconds per task) for this run")
    bench.add_argument("--retry-failed", action="store_true",
                       help="run again the tasks recorded as timeout or error; their old records move to "
                            "DIR/results.retried.jsonl")
    bench.add_argument("--no-progress", action="store_true",
                       help="no progress bar (the lines about compiling kernels are still printed)")
    bench.add_argument("--wide", action="store_true", help=WIDE_HELP)

    report = sub.add_parser("report", help="rebuild summary.csv, plots and report.html from DIR/results.jsonl")
    report.add_argument("dir", type=Path, metavar="DIR", help="a results folder written by `regpipe bench --out DIR`")
    report.add_argument("--wide", action="store_true", help=WIDE_HELP)

    run = sub.add_parser("run", help="register SOURCE onto TARGET with one pipeline")
    run.add_argument("source", help="cloud file or dataset:NAME")
    run.add_argument("target", help="cloud file or dataset:NAME")
    run.add_argument("--sampler", default=DEFAULT_SAMPLER, help=f"spec for both clouds (default: {DEFAULT_SAMPLER})")
    run.add_argument("--target-sampler", default=None, help="spec for the target (default: --sampler)")
    run.add_argument("--index", default=DEFAULT_INDEX, help=f"neighbour index spec (default: {DEFAULT_INDEX})")
    run.add_argument("--registrar", default=DEFAULT_REGISTRAR, help=f"registrar spec (default: {DEFAULT_REGISTRAR})")
    run.add_argument("--coarse", default=None, metavar="SPEC",
                     help="a coarse (global) registrar run first; the registrar starts from its estimate")
    run.add_argument("--init", type=Path, help="4 x 4 text matrix: initial guess, source -> target")
    run.add_argument("--ground-truth", type=Path, help="4 x 4 text matrix: true transform, source -> target")
    run.add_argument("--output", type=Path, help="write the aligned source cloud to this file (format by suffix, as --output of sample)")
    run.add_argument("--seed", type=count(0), default=0,
                     help="seed of the samplers' and registrars' random choices (an integer >= 0; default: 0)")
    run.add_argument("--success-rotation-deg", type=threshold, default=SUCCESS_ROTATION_DEG, metavar="DEG",
                     help="with ground truth: success needs a rotation error below this "
                          f"(default: {SUCCESS_ROTATION_DEG:g}, as bench.success)")
    run.add_argument("--success-translation-rel", type=threshold, default=SUCCESS_TRANSLATION_REL,
                     metavar="FRACTION",
                     help="with ground truth: success needs a translation error below this fraction of the target's "
                          f"diagonal (default: {SUCCESS_TRANSLATION_REL:g}, as bench.success)")
    run.add_argument("--time-limit", type=positive_seconds, default=None, metavar="S",
                     help="stop the run after S seconds (warm-up included), exit status 2; the run then goes to a "
                          "child process, as it does whenever a part is a plugin's (so that a crash of native code "
                          "is one line, not a dead command)")
    run.add_argument("--fail-on-miss", action="store_true",
                     help="exit with status 1 when the estimate misses the thresholds (needs ground truth)")
    run.add_argument("--json", action="store_true",
                     help="print the run's record (RunRecord, as in a sweep's results.jsonl) as one JSON object "
                          "instead of the table and the verdict")
    run.add_argument("--wide", action="store_true", help=WIDE_HELP)
    return parser
