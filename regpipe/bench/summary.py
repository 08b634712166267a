"""Per (problem, pipeline) statistics of a sweep's records, as rows and CSV; runs.jsonl as rows.

The terminal table of these rows is regpipe.cli.tables.bench_table (it fits the console).

The columns are made of the record's own field names (STATISTICS, STAGES), so a summary row's keys are
written once, here, from those of regpipe/record.py.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

import attrs
import numpy as np

from regpipe.bench.environment import CORE_LIBRARIES
from regpipe.bench.results import COUNTS
from regpipe.files import atomic_write
from regpipe.record import CoarseStage, RunRecord, Timings, as_records

#: Record fields summarised over a group's finished trials, and the percentiles of each (50: the median).
STATISTICS = (("rotation_error_deg", (50, 90)), ("translation_error_rel", (50, 90)), ("translation_error", (50, 90)),
              ("correspondence_rmse", (50,)), ("iterations", (50,)), ("time_to_accuracy_s", (50,)))
STAGES = ("sample_s", "index_build_s", "coarse_s", "register_s", "total_s")  # Timings fields; their medians
#: The coarse stage's (CoarseStage fields), over the finished trials that had one.
COARSE_STATISTICS = (("rotation_error_deg", (50,)),)


def _column(field: str, q: int) -> str:
    return f"{field}_{'median' if q == 50 else f'p{q}'}"


COLUMNS = [
    "problem", "pipeline", "trials", "ok", "timeouts", "errors", "success_rate", "recall_rate",
    *(_column(field, q) for field, qs in STATISTICS for q in qs),
    *(_column(f"coarse_{field}", q) for field, qs in COARSE_STATISTICS for q in qs),
    *(_column(stage, 50) for stage in STAGES), "warmup_s_total", "time_to_success_s_median",
    "success_total_s_median",
]


def time_to_success(record: RunRecord) -> float | None:
    """How long a successful trial took to meet the thresholds, end to end: the stages before the fine registrar
    plus its time to accuracy, or (a registrar without per-iteration history) the whole total; None for a miss.

    One measure for every pipeline, so that a ranking by it is fair: a slow pipeline that creeps under the threshold
    in its last iteration does not beat one that crosses it early and then polishes.
    """
    t = record.timings
    if not record.success or t is None or t.total_s is None:
        return None
    if record.time_to_accuracy_s is None or t.register_s is None:
        return t.total_s
    return t.total_s - t.register_s + record.time_to_accuracy_s
assert {field for field, _ in STATISTICS} <= set(attrs.fields_dict(RunRecord)) and set(STAGES) <= set(
    attrs.fields_dict(Timings)) and {field for field, _ in COARSE_STATISTICS} <= set(attrs.fields_dict(CoarseStage)), (
    "a summary column of a key that records do not have")


def judged(records: Iterable[RunRecord]) -> set[str]:
    """The problems whose benchmark has a recall criterion: those with a record it judged (RunRecord.recall not
    null, in any pipeline's trial). The synthetic and Bunny problems have none."""
    return {r.problem for r in records if r.recall is not None}


def recall_rate(group: list[RunRecord], criterion: bool) -> float | None:
    """The fraction of ``group``'s trials that met their problem's recall criterion (RunRecord.recall); timeouts,
    errors (recall null) and misses count against it, as for the success rate. None where the problem has no
    ``criterion``."""
    return sum(r.recall is True for r in group) / len(group) if criterion and group else None


def _stat(values, q: float) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.percentile(values, q)) if values else None


def groups(records: Iterable[RunRecord | dict]) -> dict[tuple[str, str], list[RunRecord]]:
    """The records by (problem, pipeline); dicts are read through the record schema."""
    grouped: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for record in as_records(records):
        grouped[(record.problem, record.pipeline)].append(record)
    return dict(grouped)


def summarise(records: Iterable[RunRecord | dict]) -> list[dict]:
    """One row per (problem, pipeline), keyed by COLUMNS."""
    rows = []
    grouped = groups(records)
    with_criterion = judged(r for group in grouped.values() for r in group)
    for (problem, pipeline), group in grouped.items():
        ok = [r for r in group if r.status == "ok"]
        row = {
            "problem": problem,
            "pipeline": pipeline,
            "trials": len(group),
            "ok": len(ok),
            "timeouts": sum(r.status == "timeout" for r in group),
            "errors": sum(r.status == "error" for r in group),
            "success_rate": sum(bool(r.success) for r in group) / len(group),
            "recall_rate": recall_rate(group, problem in with_criterion),
        }
        # time to accuracy over the trials that reached it; the success rate tells how many did
        for field, qs in STATISTICS:
            for q in qs:
                row[_column(field, q)] = _stat([getattr(r, field) for r in ok], q)
        for field, qs in COARSE_STATISTICS:
            for q in qs:
                row[_column(f"coarse_{field}", q)] = _stat([getattr(r.coarse, field) for r in ok if r.coarse], q)
        for stage in STAGES:
            row[_column(stage, 50)] = _stat([getattr(r.timings, stage) for r in ok if r.timings], 50)
        # compiling before the timed stages, outside every stage time: the first tasks in a process pay it
        row["warmup_s_total"] = sum((r.timings and r.timings.warmup_s) or 0.0 for r in group)
        row["time_to_success_s_median"] = _stat([time_to_success(r) for r in ok], 50)
        # the total time over the same, successful, trials: beside time to success, never above it
        row["success_total_s_median"] = _stat([r.timings.total_s for r in ok if r.success and r.timings], 50)
        rows.append(row)
    rows.sort(key=lambda r: (r["problem"], r["pipeline"]))
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    """summary.csv, replaced whole: a failed write (a full disk) leaves the old one."""
    with atomic_write(path, "w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row[k]) for k in COLUMNS})


#: Text that a spreadsheet would run as a formula when the file is opened (OWASP's CSV injection list).
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def _cell(value):
    """A CSV cell: empty for None; text that a spreadsheet would take for a formula (a name from a crafted
    results.jsonl) behind a quote, so it reads as text; numbers as they are."""
    if value is None:
        return ""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def _fmt(value, digits=3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


# runs.jsonl: one row per invocation ------------------------------------------------
RUN_COLUMNS = [
    "started (UTC)", "wall s", "outcome", "executor / workers x threads", "time limit s", "CPU", "cores", "Python",
    " / ".join(CORE_LIBRARIES), "regpipe and plugins (wrapped libraries)", "parallel runtimes",
    "warm-up s (workers + tasks)", " / ".join(COUNTS),
]


def run_rows(runs) -> list[dict[str, list[str]]]:
    """Each run's environment as text, one list of lines per RUN_COLUMNS cell; a missing or odd value shows as -.

    runs.jsonl is read tolerantly, so nothing here assumes a key is present or of its type.
    """
    return [dict(zip(RUN_COLUMNS, _run_cells(run))) for run in runs]


def _run_cells(run: dict) -> list[list[str]]:
    env = _at(run, "environment")
    libraries = _at(env, "libraries")
    counts = _at(run, "counts")
    return [
        [_text(_at(run, "started"))],
        [_seconds(_at(run, "wall_s"), 1)],
        [_text(_at(run, "outcome"))],
        [f"{_text(_at(run, 'executor'))} / {_text(_at(run, 'workers'))} x {_text(_at(run, 'threads_per_worker'))}"],
        [_fmt(_real(_at(run, "time_limit_s")), 4)],
        [_text(_at(env, "cpu"))],
        [_text(_at(env, "logical_cores"))],
        [_text(_at(env, "python"))],
        [" / ".join(_text(_at(libraries, name)) for name in CORE_LIBRARIES)],
        [f"regpipe {_text(_at(env, 'regpipe'))}", *_plugin_lines(_at(env, "plugins"))],
        _runtime_lines(_at(env, "runtime")),
        [_warmup_text(_at(run, "warmup"))],
        [" / ".join(_text(_at(counts, name)) for name in COUNTS)],
    ]


def _runtime_lines(runtime) -> list[str]:
    """The parallel runtimes' settings a run had (regpipe.runtime.in_effect): the variables set, numba's threads."""
    if not isinstance(runtime, dict):
        return ["-"]
    by_regpipe = _at(runtime, "set_by_regpipe")
    by_regpipe = by_regpipe if isinstance(by_regpipe, list) else []
    lines = [f"{name}={_text(value)}" + (" (set by regpipe)" if name in by_regpipe else "")
             for name, value in runtime.items() if name.isupper() and value is not None]
    threads, layer = _at(runtime, "numba_num_threads"), _at(runtime, "numba_threading_layer")
    if threads is not None or layer is not None:
        lines.append(f"numba: {_text(threads)} threads, {_text(layer)} layer")
    return lines or ["-"]


def _at(data, key: str):
    return data.get(key) if isinstance(data, dict) else None


def _real(value) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _text(value) -> str:
    return "-" if value is None or isinstance(value, (dict, list)) else str(value)


def _plugin_lines(plugins) -> list[str]:
    lines = []
    for plugin in plugins if isinstance(plugins, list) else []:
        wrapped = _at(plugin, "libraries")
        wrapped = ", ".join(f"{k} {_text(v)}" for k, v in wrapped.items()) if isinstance(wrapped, dict) else ""
        line = f"{_text(_at(plugin, 'distribution'))} {_text(_at(plugin, 'version'))}"
        lines.append(f"{line} ({wrapped})" if wrapped else line)
    return lines


def _seconds(value, decimals: int) -> str:
    value = _real(value)
    return "-" if value is None else f"{value:.{decimals}f}"


def _warmup_text(warmup) -> str:
    total, workers, tasks = (_seconds(_at(warmup, key), 2) for key in ("total_s", "workers_s", "tasks_s"))
    return f"{total} ({workers} + {tasks})"
