"""RunRecord: one record type for `regpipe run --json`, bench records, results.jsonl and what reads them."""

import json
import math
from pathlib import Path

import attrs
import numpy as np
import pytest

import regpipe
from regpipe.bench import results
from regpipe.bench.config import parse_config
from regpipe.bench.summary import summarise
from regpipe.bench.task import failed_record, payload, run_task, tasks_of
from regpipe.pipeline import Timings
from regpipe.record import HistoryRow, RecordError, RunRecord

PAPER = Path(__file__).parents[1] / "docs" / "paper"
HISTORY_KEYS = ["iteration", "elapsed_s", "rmse", "fitness", "correspondences", "rotation_error_deg",
                "translation_error", "translation_error_rel"]


@pytest.fixture(scope="module")
def clouds():
    source = regpipe.PointCloud(np.random.default_rng(0).normal(size=(300, 3)))
    truth = regpipe.RigidTransform.from_rotvec([0.0, 0.0, 0.1], [0.01, 0.0, 0.0])
    return source, source.transformed(truth), truth


@pytest.fixture(scope="module")
def pipeline():
    return regpipe.Pipeline(index="kdtree", registrar="icp(max_iterations=5)")


@pytest.fixture(scope="module")
def task_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("clouds") / "blob.xyz"
    np.savetxt(path, np.random.default_rng(1).normal(size=(200, 3)))
    config = parse_config({"bench": {"trials": 1}, "problems": [{"name": "p", "dataset": str(path)}],
                           "pipelines": {"a": {"registrar": "icp(max_iterations=3)"}}})
    return payload(config, tasks_of(config)[0])


@pytest.fixture(scope="module")
def task_record(task_data):
    record = run_task(task_data)
    assert record["status"] == "ok" and record["history"]
    return record


def test_records_round_trip(clouds, pipeline, task_record, task_data):
    source, target, truth = clouds
    for report in (pipeline.run(source, target, ground_truth=truth), pipeline.run(source, target)):
        record = RunRecord.of(report)
        data = RunRecord.of(report).to_dict()
        assert data == record.to_dict() and json.loads(json.dumps(data, allow_nan=False)) == data
        assert RunRecord.from_dict(data, task=False) == record
    failed = failed_record(task_data, "timeout", "over the time limit", 1.5)
    for data in (task_record, failed):
        assert RunRecord.from_dict(data).to_dict() == data
        assert RunRecord.from_dict(json.loads(json.dumps(data))) == RunRecord.from_dict(data)


def test_run_json_and_bench_records_have_the_same_keys(clouds, pipeline, task_record, task_data):
    source, target, truth = clouds
    with_truth, without = RunRecord.of(pipeline.run(source, target, ground_truth=truth)).to_dict(), RunRecord.of(pipeline.run(source, target)).to_dict()
    failed = failed_record(task_data, "error", "boom")
    assert list(with_truth) == list(without) == list(task_record) == list(failed) == [
        f.name for f in attrs.fields(RunRecord)]
    for data in (with_truth, without, task_record):
        assert all(list(row) == HISTORY_KEYS for row in data["history"])
    assert list(with_truth["timings"]) == list(task_record["timings"]) == list(failed["timings"])
    # without ground truth the error keys are there, null
    assert all(without["history"][0][key] is None for key in HISTORY_KEYS[5:]) and without["rotation_error_deg"] is None
    assert all(row["correspondences"] is not None and row["translation_error_rel"] is not None
               for row in task_record["history"])
    # a lone run has no task: its task keys are null
    assert with_truth["problem"] is with_truth["trial"] is with_truth["success"] is None
    assert with_truth["status"] == "ok"
    # a failed task: the same keys, nulls where nothing was measured
    assert failed["success"] is False and failed["history"] == [] and failed["iterations"] is None
    assert failed["timings"]["total_s"] is None and failed["error"] == "boom"


@pytest.mark.parametrize("make, message", [
    (lambda: RunRecord(problem=1), "problem must be a string or null, got 1"),
    (lambda: RunRecord(status="done"), 'status must be one of ok, timeout, error, got "done"'),
    (lambda: RunRecord(trial=-1), "trial must be an integer >= 0 or null, got -1"),
    (lambda: RunRecord(rotation_error_deg="1"), 'rotation_error_deg must be an angle of 0 to 180 degrees or null, '
                                                'got "1"'),
    (lambda: RunRecord(transform=[[1, 0], [0, 1]]), "transform must be a rigid 4 x 4 transform"),
    (lambda: RunRecord(history=[{"elapsed_s": 0}]), "history must be a tuple of HistoryRow"),
    (lambda: HistoryRow(correspondences=2.5), "correspondences must be an integer >= 0 or null, got 2.5"),
])
def test_a_bad_value_is_refused_naming_its_key(make, message):
    with pytest.raises(RecordError) as caught:
        make()
    assert str(caught.value).startswith(message)


def test_the_pipelines_timings_refuse_what_is_not_seconds():
    for bad in ("x", -1.0, True):
        with pytest.raises(regpipe.InputError, match=r"timings.total_s must be a number >= 0 or None"):
            Timings(total_s=bad)
    assert Timings(total_s=float("nan")).total_s is None  # not a measurement


@pytest.mark.parametrize("edit, message", [
    (lambda r: {**r, "fitness": "high"}, 'fitness must be a number or null, got "high"'),
    (lambda r: {**r, "source_points": -3}, "source_points must be an integer >= 0 or null, got -3"),
    (lambda r: {**r, "problem": None}, "problem must be a string, got null"),
    (lambda r: {**r, "timings": {**r["timings"], "total_s": -1}}, "timings.total_s must be a number of seconds from 0 to 1e9 "
                                                                            "or null"),
    (lambda r: {**r, "history": [{**r["history"][0], "correspondences": "many"}]},
     'history[0].correspondences must be an integer >= 0 or null, got "many"'),
    (lambda r: {**r, "history": [{**r["history"][0], "iteration": True}]},
     "history[0].iteration must be an integer >= 0 or null, got true"),
])
def test_reading_names_the_key_path(task_record, edit, message):
    with pytest.raises(RecordError) as caught:
        RunRecord.from_dict(edit(task_record))
    assert str(caught.value).startswith(message)


def test_non_finite_numbers_are_null_when_a_record_is_made(task_record):
    record = RunRecord.from_dict({**task_record, "fitness": math.nan, "translation_error_rel": math.inf,
                                  "timings": {**task_record["timings"], "total_s": -math.inf}})
    assert record.fitness is None and record.translation_error_rel is None and record.timings.total_s is None
    assert HistoryRow(elapsed_s=math.nan).elapsed_s is None


def test_records_of_earlier_versions_still_read():
    path = PAPER / "exp1-bunny" / "results.jsonl"
    raw = json.loads(path.read_text().splitlines()[0])
    assert "correspondences" not in raw["history"][0] and "warmup_s" not in raw["timings"]  # written before them
    records = results.read(path)
    assert len(records) == 260 and all(isinstance(r, RunRecord) for r in records)  # 220 old, 40 of today's format
    newer = [r for r in records if r.pipeline in ("raw-icp-plane", "raw-gicp")]
    assert len(newer) == 40 and all(r.history[0].correspondences is not None and r.transform for r in newer)
    first = records[0]
    assert first.history[0].correspondences is None and first.timings.warmup_s is None and first.transform is None
    assert first.fingerprint is None and first.history[0].rotation_error_deg == raw["history"][0]["rotation_error_deg"]
    # the summary takes records or their dicts alike: dicts are read through the same schema
    assert summarise(records) == summarise([raw for raw in map(json.loads, path.read_text().splitlines())])
