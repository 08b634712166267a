"""Rerunning a sweep: --retry-failed, --time-limit and the per-invocation log runs.jsonl."""

import json
import os
import platform
import shutil
import sys
from datetime import datetime, timedelta
from importlib import metadata

import numpy as np
import pytest

from regpipe.bench import results as results_file
from regpipe.bench import run_bench
from regpipe.bench.config import parse_config
from regpipe.bench.environment import gather
from regpipe.bench.report import build_report
from regpipe.bench.task import failed_record, payload, tasks_of
from regpipe.cli import main

TINY = """
[bench]
trials = 2
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
base_sampler = "random(n=300)"
rotation_deg = 5
[pipelines.icp]
registrar = "icp(max_iterations=5)"
"""
KEYS = [("bunny", "icp", 0), ("bunny", "icp", 1)]
RUN_KEYS = {"started", "ended", "wall_s", "outcome", "command", "executor", "workers", "threads_per_worker", "time_limit_s", "retry_failed",
            "counts", "warmup", "environment", "config_folder"}


def bench(monkeypatch, *args) -> int:
    """`regpipe bench ARGS` in this process (workers still start as their own processes)."""
    argv = ["bench", *args, "--workers", "1", "--no-progress"]
    monkeypatch.setattr(sys, "argv", ["regpipe", *argv])  # what runs.jsonl records as the command line
    return main(argv)


def keys_of_text(text):
    return [(r["problem"], r["pipeline"], r["trial"]) for r in map(json.loads, text.splitlines())]


def keys_of(path):
    return keys_of_text(path.read_text())


def runs_of(out):
    return [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A sweep where every task timed out, then the same folder rerun with --retry-failed and a large limit."""
    folder = tmp_path_factory.mktemp("rerun")
    config, out = folder / "tiny.toml", folder / "out"
    config.write_text(TINY)
    with pytest.MonkeyPatch.context() as monkeypatch:
        # built-ins only: each timeout replaces the worker, and third-party plugins only slow its start
        monkeypatch.setenv("REGPIPE_DISABLE_PLUGIN_AUTOLOAD", "1")
        monkeypatch.delenv("REGPIPE_PLUGINS", raising=False)
        assert bench(monkeypatch, str(config), "--out", str(out), "--time-limit", "0.001") == 0
        first = (out / "results.jsonl").read_text()
        assert bench(monkeypatch, str(config), "--out", str(out), "--retry-failed", "--time-limit", "300") == 0
    return config, out, first


@pytest.mark.slow  # the sweeps of `swept`
def test_a_tiny_limit_times_out_and_a_retry_replaces_every_record(swept):
    _, out, first = swept
    assert sorted(keys_of_text(first)) == KEYS
    assert {json.loads(line)["status"] for line in first.splitlines()} == {"timeout"}
    live = out / "results.jsonl"
    assert sorted(keys_of(live)) == KEYS  # each key exactly once
    assert {r.status for r in results_file.read(live)} == {"ok"}
    assert (out / "results.retried.jsonl").read_text() == first  # the replaced records, verbatim



@pytest.mark.slow  # the sweeps of `swept`
def test_each_invocation_logs_one_run(swept):
    config, out, _ = swept
    timed_out, retried = runs_of(out)
    for run in (timed_out, retried):
        assert set(run) == RUN_KEYS
        started, ended = datetime.fromisoformat(run["started"]), datetime.fromisoformat(run["ended"])
        assert started.utcoffset() == ended.utcoffset() == timedelta(0) and started <= ended
        assert run["wall_s"] > 0 and run["outcome"] == "finished"
        assert run["command"][1:4] == ["bench", str(config), "--out"]
        assert run["executor"] == "local" and run["workers"] == 1
        warmup = run["warmup"]
        assert warmup["total_s"] == pytest.approx(warmup["workers_s"] + warmup["tasks_s"]) and warmup["total_s"] >= 0
    assert timed_out["time_limit_s"] == 0.001 and not timed_out["retry_failed"]
    assert timed_out["counts"] == {"ok": 0, "error": 0, "timeout": 2, "skipped": 0, "retried": 0}
    assert retried["time_limit_s"] == 300 and retried["retry_failed"]
    assert retried["counts"] == {"ok": 2, "error": 0, "timeout": 0, "skipped": 0, "retried": 2}

    env = retried["environment"]
    assert env["python"] == platform.python_version() and env["logical_cores"] >= 1 and env["cpu"]
    assert env["libraries"] == {"numpy": np.__version__, "scipy": metadata.version("scipy"),
                                "numba": metadata.version("numba")}
    assert env["regpipe"] == metadata.version("regpipe")
    plugins = {p["distribution"]: p for p in env["plugins"]}
    installed = {ep.dist.metadata["Name"] for ep in metadata.entry_points(group="regpipe") if ep.dist} - {"regpipe"}
    assert set(plugins) == installed
    for plugin in plugins.values():
        assert plugin["version"] == metadata.version(plugin["distribution"])
        assert "numpy" not in plugin["libraries"] and "regpipe" not in plugin["libraries"]  # only what it wraps
    if "regpipe-open3d" in plugins:
        assert plugins["regpipe-open3d"]["libraries"]["open3d"] == metadata.version("open3d")
    # the parallel runtimes' settings the workers inherited: the command set the passive wait policy (regpipe.runtime)
    assert env["runtime"]["OMP_WAIT_POLICY"] == os.environ.get("OMP_WAIT_POLICY") is not None
    assert {"GOMP_SPINCOUNT", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "numba_threading_layer"} <= set(env["runtime"])


@pytest.mark.slow  # the sweeps of `swept`
def test_the_report_shows_the_environment_of_each_run(swept):
    _, out, _ = swept
    page = (out / "report.html").read_text()
    env = runs_of(out)[-1]["environment"]
    assert '<h2 id="runs">Environment of each run</h2>' in page and page.count(f"<td>local / 1 x {os.cpu_count() or 1}</td>") == 2
    for value in (env["cpu"], env["python"], env["libraries"]["numpy"], env["libraries"]["numba"], "0.001"):
        assert value in page
    for plugin in env["plugins"]:
        assert f"{plugin['distribution']} {plugin['version']}" in page


@pytest.mark.slow  # the sweeps of `swept`
def test_retry_with_nothing_failed_reruns_nothing(swept, tmp_path, monkeypatch):
    config, done, _ = swept
    out = tmp_path / "copy"
    shutil.copytree(done, out)
    before = (out / "results.jsonl").read_bytes()
    assert bench(monkeypatch, str(config), "--out", str(out), "--retry-failed") == 0
    assert (out / "results.jsonl").read_bytes() == before
    assert (out / "results.retried.jsonl").read_bytes() == (done / "results.retried.jsonl").read_bytes()
    assert runs_of(out)[-1]["counts"] == {"ok": 0, "error": 0, "timeout": 0, "skipped": 2, "retried": 0}


@pytest.mark.parametrize("value, problem", [
    ("0", "must be > 0, got 0"), ("-1", "must be > 0, got -1"), ("nan", "must be > 0, got nan"),
    ("2e6", "must be at most 1e+06 s, got 2e6"), ("soon", "expected a number of seconds, got 'soon'"),
])
def test_a_bad_time_limit_is_one_line(tmp_path, capsys, value, problem):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    assert main(["bench", str(config), "--out", str(tmp_path / "o"), "--time-limit", value]) == 2
    err = capsys.readouterr().err
    assert err == f"regpipe: error: argument --time-limit: {problem} (see `regpipe bench --help`)\n"
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- without worker processes

CONFIG = {"bench": {"trials": 3}, "problems": [{"name": "p", "dataset": "x.ply"}], "pipelines": {"a": {}}}


def record(config, trial: int, status: str, **timings) -> dict:
    return {**failed_record(payload(config, tasks_of(config)[trial]), status, f"{status} here"),
            **({"timings": timings} if timings else {})}


class Fake:
    """An executor that records each task as an error (warm-up 0.25 s each), or stops with Ctrl-C at once."""

    name, workers, time_limit_s, warmup_s = "fake", 1, 5.0, 0.5

    def __init__(self, interrupt: bool = False):
        self.interrupt, self.ran = interrupt, []

    def map(self, payloads, on_result):
        for p in payloads:
            if self.interrupt:
                raise KeyboardInterrupt
            self.ran.append(p["task"]["trial"])
            on_result({**failed_record(p, "error", "again"), "timings": {"total_s": 0.1, "warmup_s": 0.25}})


def write_records(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_duplicates_of_an_older_folder_count_once_and_a_retry_sets_them_aside(tmp_path):
    config = parse_config(CONFIG)
    live = tmp_path / "results.jsonl"
    old = [record(config, 0, "timeout"), record(config, 1, "error"), record(config, 1, "timeout"),
           record(config, 2, "error"), {**record(config, 2, "error"), "error": "later"}]
    write_records(live, old)
    latest = {r.trial: r for r in results_file.read(live)}  # the last line of a task wins
    assert sorted(latest) == [0, 1, 2] and latest[1].status == "timeout" and latest[2].error == "later"

    executor = Fake()
    counts = run_bench(config, tmp_path, executor, progress=False)  # without the flag, timeouts are done, errors not
    assert executor.ran == [2] and counts["skipped"] == 2 and counts["retried"] == 1
    lines = live.read_text().splitlines()
    assert lines[:5] == [json.dumps(r) for r in old] and len(lines) == 6  # appended: a task's last line counts

    executor = Fake()
    counts = run_bench(config, tmp_path, executor, progress=False, retry_failed=True)
    assert sorted(executor.ran) == [0, 1, 2] and counts["retried"] == 3 and counts["error"] == 3
    assert sorted(keys_of(live)) == [("p", "a", 0), ("p", "a", 1), ("p", "a", 2)]
    archived = (tmp_path / "results.retried.jsonl").read_text().splitlines()
    assert sorted(archived) == sorted(lines)  # nothing lost, each line once
    run = runs_of(tmp_path)[-1]
    assert run["warmup"] == {"workers_s": 0.5, "tasks_s": 0.75, "total_s": 1.25}
    assert (run["executor"], run["workers"], run["time_limit_s"]) == ("fake", 1, 5.0)


def test_an_interrupted_retry_loses_nothing_and_a_resume_finishes_it(tmp_path):
    config = parse_config(CONFIG)
    live = tmp_path / "results.jsonl"
    ok = {**record(config, 1, "error"), "status": "ok"}  # status is all the runner reads
    write_records(live, [record(config, 0, "timeout"), ok, record(config, 2, "error")])
    with pytest.raises(KeyboardInterrupt):
        run_bench(config, tmp_path, Fake(interrupt=True), progress=False, retry_failed=True)
    assert keys_of(live) == [("p", "a", 1)]  # the failed records are in the archive, not lost
    assert keys_of(tmp_path / "results.retried.jsonl") == [("p", "a", 0), ("p", "a", 2)]
    run = runs_of(tmp_path)[-1]
    assert run["outcome"] == "interrupted" and run["counts"]["retried"] == 2

    executor = Fake()
    run_bench(config, tmp_path, executor, progress=False)  # a plain resume runs what the retry did not
    assert sorted(executor.ran) == [0, 2] and sorted(keys_of(live)) == [("p", "a", 0), ("p", "a", 1), ("p", "a", 2)]
    assert len(runs_of(tmp_path)) == 2


def test_a_crash_between_archive_and_live_file_archives_each_line_once(tmp_path, monkeypatch):
    config = parse_config({**CONFIG, "bench": {"trials": 2}})
    live = tmp_path / "results.jsonl"
    write_records(live, [record(config, 0, "timeout"), record(config, 1, "error")])
    before = live.read_bytes()
    real = results_file.write_bytes_atomically

    def crash_on_live_file(path, data, mode=0o644):
        if path.name == results_file.RESULTS:
            raise OSError(28, "No space left on device", str(path))
        real(path, data, mode)

    monkeypatch.setattr(results_file, "write_bytes_atomically", crash_on_live_file)
    with pytest.raises(OSError):
        run_bench(config, tmp_path, Fake(), progress=False, retry_failed=True)
    assert live.read_bytes() == before and runs_of(tmp_path)[-1]["outcome"].startswith("error: OSError")
    monkeypatch.setattr(results_file, "write_bytes_atomically", real)
    run_bench(config, tmp_path, Fake(), progress=False, retry_failed=True)
    assert (tmp_path / "results.retried.jsonl").read_bytes() == before
    assert sorted(keys_of(live)) == [("p", "a", 0), ("p", "a", 1)]
    assert [f.name for f in tmp_path.iterdir() if f.name.endswith(".tmp")] == []


def test_malformed_runs_lines_are_skipped_with_a_note(tmp_path):
    (tmp_path / "results.jsonl").write_text(
        '{"problem": "p", "pipeline": "a", "trial": 0, "status": "error", "success": false}\n')
    good = {"started": "<script>alert(1)</script>", "workers": [1], "counts": "many",
            "environment": {"plugins": [{"distribution": "x&y", "libraries": {"lib": "<1>"}}, 7]}}
    (tmp_path / "runs.jsonl").write_bytes(
        b"not json\n[1, 2]\n\xff\n" + json.dumps(good).encode() + b"\n" + b'{"torn": ')
    runs = results_file.read_runs(tmp_path / "runs.jsonl")
    assert len(runs.runs) == 1 and [note.split(":")[1] for note in runs.skipped] == ["1", "2", "3", "5"]
    build_report(tmp_path)
    page = (tmp_path / "report.html").read_text()
    assert "<script>alert(1)</script>" not in page and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "x&amp;y - (lib &lt;1&gt;)" in page and "runs.jsonl:2: expected an object, got [1, 2], skipped" in page


def test_the_environment_is_plain_data():
    data = gather().to_dict()
    assert json.loads(json.dumps(data)) == data
