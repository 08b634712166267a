"""A sweep of a million trials (issue 26, item 7): tasks are streamed to the executor, never listed, so the main
process holds a few payloads at a time whatever the trial count."""

import itertools

import pytest

from regpipe.bench import run_bench
from regpipe.bench.config import parse_config
from regpipe.bench.executors import LocalExecutor
from regpipe.bench.task import payload, pipeline_payload, tasks_of

MILLION = {
    "bench": {"trials": 1_000_000},
    "problems": [{"name": "bunny", "dataset": "stanford-bunny", "base_sampler": "random(n=300)", "rotation_deg": 5}],
    "pipelines": {"tiny": {"sampler": "identity", "registrar": "icp(max_iterations=2)"}},
}


class Sampling:
    """An executor that takes three payloads of whatever it is given, runs none, and notes how it was given them."""

    def __init__(self):
        self.taken, self.stream = [], None

    def map(self, payloads, on_result):
        self.stream = iter(payloads) is payloads  # an iterator, not a list made beforehand
        self.taken = list(itertools.islice(payloads, 3))


def test_run_bench_streams_the_tasks(tmp_path):
    executor = Sampling()
    counts = run_bench(parse_config(MILLION), tmp_path / "out", executor, progress=False)
    assert executor.stream and [p["task"]["trial"] for p in executor.taken] == [0, 1, 2]
    assert counts["ok"] == 0 and counts["skipped"] == 0


@pytest.mark.slow  # worker processes
def test_the_local_executor_takes_the_stream_a_few_at_a_time(tmp_path):
    config = parse_config({**MILLION, "bench": {"trials": 20}})
    pulled = []

    def stream():
        for task in tasks_of(config):
            pulled.append(task.trial)
            yield payload(config, task)

    seen = []

    def on_result(record):
        seen.append((record["trial"], len(pulled)))

    pipelines = [{"pipeline": pipeline_payload(q)} for q in config.pipelines]
    LocalExecutor(workers=2, time_limit_s=60).map(stream(), on_result, pipelines)
    assert sorted(trial for trial, _ in seen) == list(range(20))
    # when the first record came back, the two workers had one task each and one more waited: no more was pulled
    assert seen[0][1] <= 3
