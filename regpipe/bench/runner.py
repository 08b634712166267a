"""Run a sweep into a folder: skip what is done, append what finishes, then summarise."""

from __future__ import annotations

import shutil
from pathlib import Path

from regpipe.bench import results
from regpipe.bench.config import BenchConfig
from regpipe.bench.task import payload, tasks_of
from regpipe.result import json_safe


def run_bench(config: BenchConfig, out: Path, executor, *, progress: bool = True) -> dict:
    """Run every unfinished task of ``config`` into ``out``; returns counts of what happened."""
    tasks = tasks_of(config)  # first: a sweep too big to list is refused before the folder is touched
    out.mkdir(parents=True, exist_ok=True)
    copy = out / "config.toml"
    if config.source and Path(config.source).resolve() != copy.resolve():
        shutil.copyfile(config.source, copy)  # the report names the config it came from
    path = out / results.RESULTS
    results.repair(path)
    done = {(r["problem"], r["pipeline"], r["trial"]) for r in results.read(path)}
    todo = [t for t in tasks if t.key not in done]
    counts = {"skipped": len(done), "ok": 0, "error": 0, "timeout": 0}

    with results.Appender(path) as appender, _Progress(len(todo), progress) as bar:
        def on_result(record: dict) -> None:
            record = json_safe(record)  # whatever the executor: a NaN must not cost the record
            appender.add(record)
            counts[record["status"]] = counts.get(record["status"], 0) + 1
            bar.advance(record)

        executor.map((payload(config, t) for t in todo), on_result)
    return counts


class _Progress:
    """A rich progress bar with ETA (nothing when disabled)."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and total > 0

    def __enter__(self):
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(), transient=False)
            self.progress.start()
            self.task = self.progress.add_task("bench", total=self.total)
        return self

    def advance(self, record: dict) -> None:
        if self.enabled:
            label = f"{record['problem']} / {record['pipeline']} #{record['trial']}: {record['status']}"
            self.progress.update(self.task, advance=1, description=label[:60])

    def __exit__(self, *exc):
        if self.enabled:
            self.progress.stop()
