"""One task = one (problem, pipeline, trial): its seeds, its run, its JSON record.

Seeds come from the base seed and the task's names, never from the order in
which tasks run, so any executor gives the same problems and the same samples.
The problem of a trial is the same for every pipeline; only the pipeline's own
sampling seed differs.
"""

from __future__ import annotations

import time
import traceback
import zlib
from typing import Any

import attrs
import numpy as np

from regpipe.bench.config import BenchConfig, ScanPair, Synthetic, too_many_tasks
from regpipe.bench.fingerprint import fingerprint as fingerprint_of
from regpipe.bench.problems import make_problem
from regpipe.errors import RegpipeError, SpecError
from regpipe.pipeline import Pipeline
from regpipe.result import json_safe
from regpipe.spec import parse_spec


@attrs.frozen
class Task:
    problem: str
    pipeline: str
    trial: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.problem, self.pipeline, self.trial)


def _stable(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def problem_seed(base: int, problem: str, trial: int) -> int:
    return int(np.random.SeedSequence(base, spawn_key=(_stable(problem), trial)).generate_state(1)[0])


def task_seed(base: int, task: Task) -> int:
    key = (_stable(task.problem), _stable(task.pipeline), task.trial)
    return int(np.random.SeedSequence(base, spawn_key=key).generate_state(1)[0])


def tasks_of(config: BenchConfig) -> list[Task]:
    # checked again here: `--trials` replaces bench.trials after the config was validated
    problem = too_many_tasks(len(config.problems), len(config.pipelines), config.trials)
    if problem:
        raise SpecError(f"too many tasks: {problem} (lower bench.trials or --trials)")
    return [Task(p.name, q.name, t) for p in config.problems for q in config.pipelines for t in range(config.trials)]


def payload(config: BenchConfig, task: Task, fingerprint: str | None = None) -> dict[str, Any]:
    """Everything a worker needs, as plain JSON-able data.

    ``fingerprint``: the task's (fingerprint.fingerprints, computed once per sweep); worked out here if not given.
    """
    if fingerprint is None:
        fingerprint = fingerprint_of(config, task.problem, task.pipeline)
    problem = attrs.asdict(config.problem(task.problem))
    spec = config.pipeline(task.pipeline)
    return {
        "task": attrs.asdict(task),
        "problem": problem,
        "pipeline": {k: None if getattr(spec, k) is None else str(getattr(spec, k))
                     for k in ("sampler", "target_sampler", "index", "registrar")},
        "seed": task_seed(config.seed, task),
        "problem_seed": problem_seed(config.seed, task.problem, task.trial),
        "thresholds": [config.success_rotation_deg, config.success_translation_rel],
        "fingerprint": fingerprint,
    }


def _problem_from(data: dict[str, Any]) -> Synthetic | ScanPair:
    data = dict(data)
    kind = data.pop("type")
    data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    return Synthetic(**data) if kind == "synthetic" else ScanPair(**data)


def base_record(data: dict[str, Any]) -> dict[str, Any]:
    # the fingerprint tells a resume whether the record is of the current configuration
    return {**data["task"], "seed": data["seed"], "problem_seed": data["problem_seed"],
            "fingerprint": data.get("fingerprint")}


def failed_record(data: dict[str, Any], status: str, message: str, elapsed: float | None = None) -> dict[str, Any]:
    return {**base_record(data), "status": status, "error": message, "success": False,
            "rotation_error_deg": None, "translation_error": None, "translation_error_rel": None,
            "iterations": None, "converged": False, "timings": {"total_s": elapsed}, "history": []}


def run_task(data: dict[str, Any]) -> dict[str, Any]:
    """Run one task from its payload; never raises (errors become status 'error')."""
    start = time.perf_counter()
    try:
        record = _run(data)
    except RegpipeError as exc:
        record = failed_record(data, "error", f"{type(exc).__name__}: {exc}", time.perf_counter() - start)
    except Exception as exc:  # a crashing plugin must not end the sweep
        last = traceback.extract_tb(exc.__traceback__)[-1]
        where = f" ({last.filename.rsplit('/', 1)[-1]}:{last.lineno})"
        record = failed_record(data, "error", f"{type(exc).__name__}: {exc}{where}", time.perf_counter() - start)
    return json_safe(record)  # an error relative to a zero diagonal is inf: null in JSON


def _pipeline(data: dict[str, Any]) -> Pipeline:
    spec = data["pipeline"]
    return Pipeline(
        parse_spec(spec["sampler"]),
        None if spec["target_sampler"] is None else parse_spec(spec["target_sampler"]),
        parse_spec(spec["index"]),
        parse_spec(spec["registrar"]),
    )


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


def _run(data: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(_problem_from(data["problem"]), np.random.default_rng(data["problem_seed"]))
    pipeline = _pipeline(data)
    report = pipeline.run(problem.source, problem.target, initial=problem.initial, ground_truth=problem.truth,
                          seed=data["seed"])
    rotation_limit, translation_limit = data["thresholds"]
    r, e = report.result, report.error
    history, time_to_accuracy = [], None
    for record, err in zip(r.history, report.history_errors):
        history.append({
            "iteration": record.iteration, "elapsed_s": record.elapsed_s, "rmse": record.rmse,
            "fitness": record.fitness, "rotation_error_deg": err.rotation_deg,
            "translation_error": err.translation, "translation_error_rel": err.translation_rel,
        })
        if time_to_accuracy is None and err.rotation_deg < rotation_limit and err.translation_rel < translation_limit:
            time_to_accuracy = record.elapsed_s
    success = e.rotation_deg < rotation_limit and e.translation_rel < translation_limit
    return {
        **base_record(data),
        "status": "ok",
        "error": None,
        "success": bool(success),
        "initial_rotation_deg": problem.initial_rotation_deg,
        "rotation_error_deg": e.rotation_deg,
        "translation_error": e.translation,
        "translation_error_rel": e.translation_rel,
        "iterations": r.iterations,
        "converged": r.converged,
        "stop_reason": r.stop_reason,
        "fitness": r.fitness,
        "inlier_rmse": r.inlier_rmse,
        "source_points": report.source_points,
        "target_points": report.target_points,
        "timings": attrs.asdict(report.timings),
        "time_to_accuracy_s": time_to_accuracy,
        "notes": r.notes,
        "history": history,
    }
