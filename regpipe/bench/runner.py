"""Run a sweep into a folder: skip what is done, append what finishes, log the invocation, then summarise."""

from __future__ import annotations

import os
import re
import stat
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import attrs

from regpipe.bench import environment, results
from regpipe.bench.config import BenchConfig
from regpipe.bench.environment import Environment
from regpipe.bench.fingerprint import fingerprints
from regpipe.bench.lock import folder_lock
from regpipe.bench.executors import DaskExecutor, LocalExecutor
from regpipe.bench.task import check_task_count, iter_tasks, payload, pipeline_payload
from regpipe.errors import one_line
from regpipe.files import write_bytes_atomically
from regpipe.record import RunRecord
from regpipe.result import json_safe


_STREAMING = (LocalExecutor, DaskExecutor)  # executors that take a stream and the pipelines to warm up


def run_bench(config: BenchConfig, out: Path, executor, *, progress: bool = True, retry_failed: bool = False) -> dict:
    """Run every unfinished task of ``config`` into ``out``; returns counts of what happened (results.COUNTS,
    and ``changed``: tasks run afresh because their record is of another configuration).

    The folder is locked for the whole invocation: a second bench on it refuses at once.
    A record whose fingerprint differs from its task's moves to results.stale.jsonl and the task
    runs again. A task whose latest record is an error is not done: it runs again, its new record
    appended after the old (the latest line of a task counts); a timeout is a result and stays.
    With ``retry_failed``, tasks recorded as timeout or error are run again and their old records
    move to results.retried.jsonl first, so the live file keeps one record per task. ``retried``
    counts the tasks run again for either reason. Once tasks may start, the invocation is logged to
    runs.jsonl however it ends.
    """
    total = check_task_count(config)  # first: a sweep too big is refused before the folder is touched
    prints = fingerprints(config)  # one per (problem, pipeline): tasks are streamed, never listed
    expected = _Expected(config, prints)
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):  # before anything in the folder is read or written
        path = out / results.RESULTS
        results.repair(path)
        records = results.read(path)  # a malformed line stops us here, before anything is rewritten
        _keep_config(config, out)
        stale = _stale(records, expected)
        done = {r.key: r.status for r in records if r.key not in stale}
        del records  # only their keys and statuses are needed from here on
        again = results.FAILED if retry_failed else results.RERUN  # statuses that are not done
        retry = {key for key, status in done.items() if status in again and key in expected}
        todo = total - sum(1 for key in done if key in expected) + len(retry)
        pending = (t for t in iter_tasks(config) if t.key not in done or t.key in retry)
        counts = dict.fromkeys(results.COUNTS, 0) | {"skipped": len(done) - len(retry), "retried": len(retry),
                                                      "changed": len(stale)}
        clock = _Clock()
        warmup = [0.0]  # seconds of warm-up inside this invocation's records

        def on_result(data: dict) -> None:
            # read through the schema whatever the executor: a NaN becomes null, a malformed record a RecordError
            record = RunRecord.from_dict(data)
            appender.add(record.to_dict())
            counts[record.status] = counts.get(record.status, 0) + 1
            warmup[0] += (record.timings and record.timings.warmup_s) or 0.0
            bar.advance(record)

        outcome = "finished"
        try:
            if stale:  # archived before they are rerun, as retried records are
                results.set_aside(path, stale, results.STALE, superseded=False)
            if retry_failed:  # also when nothing failed: duplicates of an older folder are set aside too
                results.set_aside(path, retry)
            with results.Appender(path) as appender, _Progress(todo, progress) as bar:
                noted = hasattr(executor, "on_note")  # executors that predate it say nothing of their warm-up
                if noted:
                    executor.on_note = bar.note
                try:
                    work = (payload(config, t, expected[t.key]) for t in pending)
                    if isinstance(executor, _STREAMING):  # a stream, with the pipelines to warm up beside it
                        executor.map(work, on_result, [{"pipeline": pipeline_payload(q)} for q in config.pipelines])
                    else:
                        executor.map(work, on_result)
                finally:
                    if noted:
                        executor.on_note = None
        except KeyboardInterrupt:
            outcome = "interrupted"
            raise
        except BaseException as exc:
            outcome = f"error: {one_line(exc, with_type=True)}"
            raise
        finally:
            _log_run(out / results.RUNS, lambda: RunLog.of(clock, outcome, config, executor, counts, warmup[0],
                                                            retry_failed, out), failing=outcome != "finished")
    return counts


@attrs.frozen
class _Expected:
    """The fingerprint each task of the config must have, by task key; ``key in expected``: a task of the config."""

    config: BenchConfig
    prints: dict[tuple[str, str], str]

    def __contains__(self, key) -> bool:
        problem, pipeline, trial = key
        return (problem, pipeline) in self.prints and isinstance(trial, int) and 0 <= trial < self.config.trials

    def __getitem__(self, key) -> str:
        return self.prints[key[:2]]


def _stale(records: list[RunRecord], expected: _Expected) -> set[results.Key]:
    """Keys of the tasks of ``expected`` whose record was made by another configuration.

    A record without a fingerprint (a folder from before them) is of an unknown configuration:
    it is kept and counts as done, as it always did. Records of tasks no longer in the config stay.
    """
    stale = set()
    for record in records:
        made = record.fingerprint
        if record.key in expected and made is not None and made != expected[record.key]:
            stale.add(record.key)
    return stale


_COPY = re.compile(r"config\.(\d+)\.toml")


def _keep_config(config: BenchConfig, out: Path) -> None:
    """Copy the config to DIR/config.toml (the report shows it); a different earlier copy is kept as config.N.toml."""
    copy = out / "config.toml"
    if not config.source or Path(config.source).resolve() == copy.resolve():
        return
    text = _source_text(Path(config.source))
    if results.regular_file(copy):  # a FIFO there would hang us: an InputError naming it
        old = copy.read_bytes()
        if old == text:
            return
        numbers = [int(m[1]) for f in out.iterdir() if (m := _COPY.fullmatch(f.name))]
        latest = out / f"config.{max(numbers)}.toml" if numbers else None
        if latest is None or not results.regular_file(latest) or latest.read_bytes() != old:
            # (equal: kept already by a run stopped right after keeping it)
            write_bytes_atomically(out / f"config.{max(numbers, default=0) + 1}.toml", old)
    if text is None:
        copy.unlink(missing_ok=True)  # kept above: the report must not show a config these results are not of
    else:
        write_bytes_atomically(copy, text)


def _source_text(path: Path) -> bytes | None:
    """The config file's bytes, or None where it cannot be read twice (a pipe: `bench <(...)`)."""
    try:
        if not stat.S_ISREG(path.stat().st_mode):
            return None
    except OSError:
        return None
    return path.read_bytes()


@attrs.frozen
class Warmup:
    """Compile / warm-up seconds: the executor's workers at start-up, and the tasks' own (timings.warmup_s)."""

    workers_s: float
    tasks_s: float
    total_s: float


@attrs.frozen
class RunLog:
    """One line of runs.jsonl: one ``regpipe bench`` invocation, what it ran on and what came of it."""

    started: str  # ISO 8601, UTC
    ended: str
    wall_s: float
    outcome: str  # finished, interrupted, or error: ...
    command: tuple[str, ...]
    executor: str
    workers: int | None
    threads_per_worker: int | None  # numba / OpenMP threads each worker may use (None: the executor's own)
    time_limit_s: float
    retry_failed: bool
    counts: dict[str, int]
    warmup: Warmup
    environment: Environment
    # where the config's relative paths start, relative to the results folder (None: no config file): the report
    # rereads DIR/config.toml and resolves its paths from there, wherever the folder is checked out
    config_folder: str | None = None

    @classmethod
    def of(cls, clock: _Clock, outcome: str, config: BenchConfig, executor, counts: dict, tasks_warmup_s: float,
           retry_failed: bool, out: Path | None = None) -> RunLog:
        workers_warmup_s = float(getattr(executor, "warmup_s", 0.0) or 0.0)  # executors that predate it have none
        return cls(
            started=clock.started, ended=_now(), wall_s=time.perf_counter() - clock.start, outcome=outcome,
            command=tuple(sys.argv), executor=getattr(executor, "name", type(executor).__name__),
            workers=getattr(executor, "workers", None), threads_per_worker=getattr(executor, "threads", None),
            time_limit_s=getattr(executor, "time_limit_s", config.time_limit_s), retry_failed=retry_failed,
            counts={name: counts.get(name, 0) for name in results.COUNTS},
            warmup=Warmup(workers_warmup_s, tasks_warmup_s, workers_warmup_s + tasks_warmup_s),
            environment=environment.gather(), config_folder=_config_folder(config, out),
        )

    def to_dict(self) -> dict:
        return json_safe(attrs.asdict(self))


def _config_folder(config: BenchConfig, out: Path | None) -> str | None:
    if not config.source or out is None:
        return None
    return Path(os.path.relpath(Path(config.source).resolve().parent, Path(out).resolve())).as_posix()


class _Clock:
    def __init__(self):
        self.started, self.start = _now(), time.perf_counter()


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _log_run(path: Path, make: Callable[[], RunLog], *, failing: bool) -> None:
    try:
        results.add_run(path, make().to_dict())
    except Exception:
        if not failing:
            raise
        # the error that ended the sweep is the one to report, not a log line that could not be written


class _Progress:
    """A rich progress bar with ETA (nothing when disabled), and the executor's lines about its warm-up.

    Those lines are printed with or without the bar and a terminal (plain lines on stdout, with the bar's
    output: compiling on a cold cache can take minutes before the first task, and a pipe would otherwise show
    nothing all that time); while kernels compile, the bar says so.
    """

    LABEL = "bench"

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
            self.task = self.progress.add_task(self.LABEL, total=self.total)
        return self

    def note(self, line: str, warming: bool) -> None:
        if self.enabled:
            self.progress.console.print(line, markup=False, highlight=False, soft_wrap=True)
            self.progress.update(self.task, description="compiling kernels" if warming else self.LABEL)
        else:
            print(line, flush=True)

    def advance(self, record: RunRecord) -> None:
        if self.enabled:
            label = f"{record.problem} / {record.pipeline} #{record.trial}: {record.status}"
            self.progress.update(self.task, advance=1, description=label[:60])

    def __exit__(self, *exc):
        if self.enabled:
            self.progress.stop()
