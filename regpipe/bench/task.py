"""One task = one (problem, pipeline, trial): its payload, its seeds, its run, its record (regpipe/record.py).

Seeds come from the base seed and the task's names, never from the order in
which tasks run, so any executor gives the same problems and the same samples.
The problem of a trial is the same for every pipeline; only the pipeline's own
sampling seed differs.
"""

from __future__ import annotations

import time
import traceback
import zlib
from collections.abc import Iterator
from typing import Any

import attrs
import numpy as np

from regpipe.bench.config import PARTS, BenchConfig, spec_from_dict, too_many_tasks
from regpipe.bench.fingerprint import fingerprint as fingerprint_of
from regpipe.bench.problems import make_problem
from regpipe.errors import RegpipeError, SpecError
from regpipe.pipeline import Pipeline
from regpipe.record import RunRecord
from regpipe.spec import parse_spec


@attrs.frozen
class Task:
    """Which task: the names of its problem and pipeline (the keys of its record), and its trial."""

    problem: str
    pipeline: str
    trial: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.problem, self.pipeline, self.trial)


def _stable(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def problem_seed(base: int, problem: str, trial: int) -> int:
    """The seed of the Problem that the named problem spec gives in this trial."""
    return int(np.random.SeedSequence(base, spawn_key=(_stable(problem), trial)).generate_state(1)[0])


def task_seed(base: int, task: Task) -> int:
    key = (_stable(task.problem), _stable(task.pipeline), task.trial)
    return int(np.random.SeedSequence(base, spawn_key=key).generate_state(1)[0])


def check_task_count(config: BenchConfig) -> int:
    """The number of tasks of ``config``; a SpecError past the bound (checked again here: ``--trials`` replaces
    bench.trials after the config was validated)."""
    reason = too_many_tasks(len(config.problems), len(config.pipelines), config.trials)
    if reason:
        raise SpecError(f"too many tasks: {reason} (lower bench.trials or --trials)")
    return len(config.problems) * len(config.pipelines) * config.trials


def iter_tasks(config: BenchConfig) -> Iterator[Task]:
    """Every task of ``config``, one at a time (a million trials are never listed): problem, pipeline, trial."""
    check_task_count(config)
    return (Task(p.name, q.name, t) for p in config.problems for q in config.pipelines for t in range(config.trials))


def tasks_of(config: BenchConfig) -> list[Task]:
    return list(iter_tasks(config))


def pipeline_payload(spec) -> dict[str, str | None]:
    """A pipeline as a payload carries it: each part's spec as text, None where absent."""
    return {part: None if getattr(spec, part) is None else str(getattr(spec, part)) for _, part in PARTS}


def payload(config: BenchConfig, task: Task, fingerprint: str | None = None) -> dict[str, Any]:
    """Everything a worker needs, as plain JSON-able data.

    ``fingerprint``: the task's (fingerprint.fingerprints, computed once per sweep); worked out here if not given.
    """
    if fingerprint is None:
        fingerprint = fingerprint_of(config, task.problem, task.pipeline)
    spec = config.pipeline(task.pipeline)
    return {
        "task": attrs.asdict(task),
        "problem_spec": attrs.asdict(config.problem_spec(task.problem)),
        "pipeline": pipeline_payload(spec),
        "seed": task_seed(config.seed, task),
        "problem_seed": problem_seed(config.seed, task.problem, task.trial),
        "thresholds": [config.success_rotation_deg, config.success_translation_rel],
        "fingerprint": fingerprint,
    }


def identity(data: dict[str, Any]) -> dict[str, Any]:
    """The keys of the payload's task in its record (RunRecord's task fields).

    The fingerprint tells a resume whether the record is of the current configuration.
    """
    return {**data["task"], "seed": data["seed"], "problem_seed": data["problem_seed"],
            "fingerprint": data.get("fingerprint")}


def failed_record(data: dict[str, Any], status: str, message: str, elapsed: float | None = None) -> dict[str, Any]:
    """The record (as JSON data) of a task that ended in an error or a timeout."""
    return RunRecord.failed(status, message, elapsed, **identity(data)).to_dict()


def run_task(data: dict[str, Any]) -> dict[str, Any]:
    """Run one task from its payload; its record as JSON data. Never raises (errors become status 'error')."""
    start = time.perf_counter()
    try:
        return _run(data).to_dict()
    except RegpipeError as exc:
        return failed_record(data, "error", f"{type(exc).__name__}: {exc}", time.perf_counter() - start)
    except Exception as exc:  # a crashing plugin must not end the sweep
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f" ({last.filename.rsplit('/', 1)[-1]}:{last.lineno})"
        return failed_record(data, "error", f"{type(exc).__name__}: {exc}{where}", time.perf_counter() - start)


def _pipeline(data: dict[str, Any]) -> Pipeline:
    parts = {part: None if spec is None else parse_spec(spec) for part, spec in data["pipeline"].items()}
    return Pipeline(**parts)


def warm_up(data: dict[str, Any]) -> float:
    """Warm the task's pipeline up (compile its kernels) outside any time limit; the seconds spent.

    A pipeline that cannot be built or warmed up is left alone here: its task
    then fails and records why.
    """
    start = time.perf_counter()
    try:
        _pipeline(data).warm_up()
    except Exception:  # noqa: BLE001 - reported by the task itself
        pass
    return time.perf_counter() - start


def _run(data: dict[str, Any]) -> RunRecord:
    problem = make_problem(spec_from_dict(data["problem_spec"]), np.random.default_rng(data["problem_seed"]))
    report = _pipeline(data).run(problem.source, problem.target, initial=problem.initial, ground_truth=problem.truth,
                                 seed=data["seed"])
    # the recall criterion and information matrix are the problem's, as its type made it here from the spec
    return RunRecord.of(report, thresholds=tuple(data["thresholds"]),
                        initial_rotation_deg=problem.initial_rotation_deg, overlap=problem.overlap,
                        criterion=problem.recall, information=problem.information, truth=problem.truth,
                        **identity(data))
