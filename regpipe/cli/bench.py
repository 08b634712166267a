"""``regpipe bench`` (a sweep from a TOML config) and ``regpipe report`` (its summary, plots and page, rebuilt).

regpipe.bench is imported inside these commands only, so the other commands never load it.
"""

from __future__ import annotations

import sys

from regpipe.cli import tables
from regpipe.cli.parser import UsageError


def cmd_bench(args) -> int:
    import attrs

    from regpipe.bench import load_config, run_bench
    from regpipe.bench.config import check_components
    from regpipe.bench.executors import DaskExecutor, LocalExecutor
    from regpipe.bench.report import build_report

    config = load_config(args.config)
    if args.trials is not None:
        config = attrs.evolve(config, trials=args.trials)
    if args.time_limit is not None:
        config = attrs.evolve(config, time_limit_s=args.time_limit)
    check_components(config)
    if args.scheduler is not None and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    if args.executor == "dask":
        executor = DaskExecutor(args.scheduler, args.workers, config.time_limit_s)
    else:
        executor = LocalExecutor(args.workers, config.time_limit_s)
    counts = run_bench(config, args.out, executor, progress=not args.no_progress, retry_failed=args.retry_failed)
    rows = _report(build_report, args.out)
    console = tables.console()
    tables.show_bench(console, rows, wide=args.wide)
    retried = f"{counts['retried']} retried, " if args.retry_failed or counts["retried"] else ""
    changed = (f"{counts['changed']} rerun because their configuration changed (old records in "
               f"results.stale.jsonl), " if counts.get("changed") else "")
    console.print(
        f"{counts['ok']} ok, {counts['timeout']} timeouts, {counts['error']} errors, {retried}{changed}"
        f"{counts['skipped']} already done; "
        f"results in {args.out}/results.jsonl, summary.csv, report.html, runs.jsonl"
    )
    return _verdict(counts["error"], args.out)


def _report(build_report, folder, shown: int = 5) -> list[dict]:
    """build_report, saying on stderr which lines of results.jsonl it left out (the first few)."""
    skipped: list[str] = []
    rows = build_report(folder, skipped)
    for line in skipped[:shown]:
        print(f"regpipe: warning: skipped {line}", file=sys.stderr)
    if len(skipped) > shown:
        print(f"regpipe: warning: skipped {len(skipped) - shown} more lines (report.html lists them)", file=sys.stderr)
    return rows


def _verdict(errors: int, out) -> int:
    """Exit status 1 when a task errored, said in the last line (stdout, as `run --fail-on-miss` says its miss).

    Every errored task of the config ran in this invocation (an error is never done), so this invocation's count
    is the folder's. Timeouts are results: they leave the status 0.
    """
    if not errors:
        return 0
    tasks = "1 task" if errors == 1 else f"{errors} tasks"
    print(f'{tasks} errored: see {out}/results.jsonl (status "error"); the same command runs errored tasks again, '
          f"--retry-failed timeouts too", flush=True)  # print: one line, never folded to the console's width
    return 1


def cmd_report(args) -> int:
    from regpipe.bench.report import build_report

    rows = _report(build_report, args.dir)
    tables.show_bench(tables.console(), rows, wide=args.wide)
    print(f"wrote {args.dir}/summary.csv, report.html and the PNGs")
    return 0
