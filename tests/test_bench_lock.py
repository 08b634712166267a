"""One writer per results folder (an OS lock), and fingerprints: a changed task is run afresh, never reused."""

import contextlib
import csv
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from regpipe.bench import results as results_file
from regpipe.bench import run_bench
from regpipe.bench.config import load_config, parse_config
from regpipe.bench.fingerprint import fingerprint, fingerprints
from regpipe.bench.lock import LOCK, FolderBusy, folder_lock
from regpipe.bench.task import failed_record
from regpipe.cli import main
from regpipe.errors import InputError

TINY = """
[bench]
trials = 2
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
base_sampler = "random(n=300)"
rotation_deg = 5
[pipelines.a]
registrar = "icp(max_iterations=3)"
[pipelines.b]
registrar = "icp(max_iterations=3)"
"""
KEYS = sorted((("bunny", p, t) for p in "ab" for t in range(2)))
SLOW = """
[bench]
trials = 1
[[problems]]
name = "whole"
dataset = "stanford-bunny"
[pipelines.brute]
index = "brute"
registrar = "icp(max_iterations=50)"
"""  # seconds per iteration: holds the lock long enough to be killed holding it


def bench_argv(config, out):
    return ["bench", str(config), "--out", str(out), "--workers", "1", "--no-progress"]


def bench(capsys, config, out):
    """`regpipe bench` in this process (its worker is still a process of its own): exit status and stdout, one line."""
    code = main(bench_argv(config, out))
    captured = capsys.readouterr()
    return code, " ".join(captured.out.split()), captured.err


def bench_quietly(config, out):
    """``bench`` without capsys (module fixtures cannot have it)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(bench_argv(config, out))
    return code, " ".join(stdout.getvalue().split()), stderr.getvalue()


BUILTINS_ONLY = {"REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1", "REGPIPE_PLUGINS": ""}  # quicker starts


def popen(config, out):
    command = [sys.executable, "-m", "regpipe", *bench_argv(config, out)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **BUILTINS_ONLY}, start_new_session=True)


def keys_of(path):
    return sorted((r["problem"], r["pipeline"], r["trial"]) for r in map(json.loads, path.read_text().splitlines()))


def lines_of(path, pipeline):
    return [line for line in path.read_text().splitlines(keepends=True) if json.loads(line)["pipeline"] == pipeline]


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


# --------------------------------------------------------------------------- the lock

def test_a_bench_on_a_locked_folder_refuses_at_once_naming_the_holder(tiny, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):
        assert (out / LOCK).read_text() == f"{os.getpid()}\n"
        code, stdout, err = bench(capsys, tiny, out)
        with pytest.raises(FolderBusy):  # the context manager itself refuses too, not only the CLI
            with folder_lock(out):
                pass
    assert code == 2 and stdout == ""
    assert err == (f"regpipe: error: {out}: another `regpipe bench` is writing to it (pid {os.getpid()}); "
                   "wait for it to end or use another --out\n")
    assert sorted(f.name for f in out.iterdir()) == [LOCK]  # nothing read, copied or logged
    assert (out / LOCK).read_text() == ""  # released: no pid of a finished holder left
    with folder_lock(out):  # and free again
        pass


def test_the_report_needs_no_lock(tmp_path, capsys):
    run_bench(parse_config(CONFIG), tmp_path, Fake(), progress=False)
    with folder_lock(tmp_path):  # a bench writing: the report only reads whole lines
        assert main(["report", str(tmp_path)]) == 0, capsys.readouterr().err


@pytest.mark.parametrize("name", [LOCK, "config.toml"])
def test_a_fifo_in_place_of_the_lock_or_the_config_copy_is_refused_not_waited_on(tiny, tmp_path, name):
    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / name)
    with pytest.raises(InputError, match="not a regular file"):
        run_bench(load_config(tiny), out, Fake(), progress=False)


@pytest.mark.slow  # bench processes
def test_two_benches_racing_on_one_folder_record_each_task_once(tiny, tmp_path):
    out = tmp_path / "out"
    first, second = popen(tiny, out), popen(tiny, out)
    done = [(p, *p.communicate(timeout=300)) for p in (first, second)]
    codes = sorted(p.returncode for p, _, _ in done)
    assert codes in ([0, 0], [0, 2]), [err for _, _, err in done]
    assert keys_of(out / "results.jsonl") == KEYS  # each task exactly once
    for process, _, err in done:
        if process.returncode == 2:  # refused at once, naming the other one
            other = first if process is second else second
            assert err == (f"regpipe: error: {out}: another `regpipe bench` is writing to it (pid {other.pid}); "
                           "wait for it to end or use another --out\n")
    runs = (out / "runs.jsonl").read_text().splitlines()
    assert len(runs) == codes.count(0)  # a refused bench logs no run


@pytest.mark.slow  # bench processes
def test_the_lock_dies_with_its_holder(tiny, tmp_path, capsys, monkeypatch):
    slow, out = tmp_path / "slow.toml", tmp_path / "out"
    slow.write_text(SLOW)
    holder = popen(slow, out)
    deadline = time.time() + 120
    while time.time() < deadline and not _holds(out, holder.pid):
        assert holder.poll() is None, holder.communicate()
        time.sleep(0.02)
    assert _holds(out, holder.pid)
    os.killpg(holder.pid, signal.SIGKILL)  # the runner and its worker: no chance to unlock
    holder.communicate()
    assert (out / LOCK).read_text() == f"{holder.pid}\n"  # its pid is still written, but the lock is gone
    for name, value in BUILTINS_ONLY.items():
        monkeypatch.setenv(name, value)
    code, stdout, err = bench(capsys, tiny, out)
    assert code == 0, err
    assert [k for k in keys_of(out / "results.jsonl") if k[0] == "bunny"] == KEYS


def _holds(out, pid) -> bool:
    try:
        return (out / LOCK).read_text() == f"{pid}\n"
    except FileNotFoundError:
        return False


# --------------------------------------------------------------------------- fingerprints, through the CLI

@pytest.fixture(scope="module")
def changed(tmp_path_factory):
    """A sweep; the same command again; then pipeline b's registrar changed and the command again."""
    folder = tmp_path_factory.mktemp("changed")
    config, out = folder / "tiny.toml", folder / "out"
    config.write_text(TINY)
    with pytest.MonkeyPatch.context() as monkeypatch:
        for name, value in BUILTINS_ONLY.items():  # for the workers
            monkeypatch.setenv(name, value)
        runs = [bench_quietly(config, out)]
        first = (out / "results.jsonl").read_text()
        runs.append(bench_quietly(config, out))
        second = (out / "results.jsonl").read_text()
        files = sorted(f.name for f in out.iterdir())
        config.write_text(TINY.replace('[pipelines.b]\nregistrar = "icp(max_iterations=3)"',
                                       '[pipelines.b]\nregistrar = "icp(max_iterations=4)"'))
        runs.append(bench_quietly(config, out))
    return config, out, runs, first, second, files


@pytest.mark.slow  # the sweeps of `changed`
def test_records_carry_the_fingerprint_of_their_task(changed, tmp_path):
    _, _, _, first, *_ = changed
    (tmp_path / "tiny.toml").write_text(TINY)
    config = load_config(tmp_path / "tiny.toml")
    for record in map(json.loads, first.splitlines()):
        assert record["fingerprint"] == fingerprint(config, record["problem"], record["pipeline"])
        assert len(record["fingerprint"]) == 16 and int(record["fingerprint"], 16) >= 0


@pytest.mark.slow  # the sweeps of `changed`
def test_an_unchanged_rerun_says_everything_is_already_done(changed):
    _, out, runs, first, second, files = changed
    (code, stdout, err), (again, stdout_again, err_again) = runs[:2]
    assert code == 0 and "4 ok, 0 timeouts, 0 errors, 0 already done;" in stdout, err
    assert again == 0 and "0 ok, 0 timeouts, 0 errors, 4 already done;" in stdout_again, err_again
    assert "rerun" not in stdout_again and second == first
    assert "results.stale.jsonl" not in files and "config.1.toml" not in files  # no archive, no kept config


@pytest.mark.slow  # the sweeps of `changed`
def test_a_changed_registrar_reruns_exactly_its_tasks_and_archives_their_records(changed):
    _, out, runs, first, *_ = changed
    code, stdout, err = runs[2]
    assert code == 0, err
    assert ("2 ok, 0 timeouts, 0 errors, 2 rerun because their configuration changed "
            "(old records in results.stale.jsonl), 2 already done;") in stdout
    live = out / "results.jsonl"
    assert keys_of(live) == KEYS  # each task once, the report counts the config's trials
    old_b = [line for line in first.splitlines(keepends=True) if json.loads(line)["pipeline"] == "b"]
    assert (out / "results.stale.jsonl").read_text() == "".join(old_b)  # verbatim, nothing lost
    assert "".join(lines_of(live, "a")) == "".join(
        line for line in first.splitlines(keepends=True) if json.loads(line)["pipeline"] == "a")  # untouched
    new_b = [json.loads(line) for line in lines_of(live, "b")]
    assert {r["fingerprint"] for r in new_b}.isdisjoint(json.loads(line)["fingerprint"] for line in old_b)
    assert all(r["iterations"] <= 4 for r in new_b)
    with open(out / "summary.csv", newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [(r["pipeline"], r["trials"]) for r in rows] == [("a", "2"), ("b", "2")]  # the config's trials, not 4


@pytest.mark.slow  # the sweeps of `changed`
def test_earlier_configs_are_kept_not_overwritten(changed):
    config, out, *_ = changed
    assert (out / "config.1.toml").read_text() == TINY
    assert (out / "config.toml").read_text() == config.read_text() != TINY
    assert sorted(f.name for f in out.glob("config*.toml")) == ["config.1.toml", "config.toml"]


# --------------------------------------------------------------------------- without worker processes

CONFIG = {"bench": {"trials": 2}, "problems": [{"name": "p", "dataset": "x.ply"}],
          "pipelines": {"a": {"registrar": "icp(max_iterations=3)"}, "b": {}}}


class Fake:
    """An executor that records each task as a timeout at once (a result: done), through the runner's own
    payloads."""

    name, workers, time_limit_s, warmup_s = "fake", 1, 5.0, 0.0

    def __init__(self):
        self.ran = []

    def map(self, payloads, on_result):
        for p in payloads:
            self.ran.append((p["task"]["pipeline"], p["task"]["trial"]))
            on_result(failed_record(p, "timeout", "fake"))


def test_an_old_folder_without_fingerprints_still_resumes(tmp_path):
    config = parse_config(CONFIG)
    run_bench(config, tmp_path, Fake(), progress=False)
    live = tmp_path / "results.jsonl"
    records = [json.loads(line) for line in live.read_text().splitlines()]
    old = [{k: v for k, v in r.items() if k != "fingerprint"} for r in records[:-1]]  # as written before them
    live.write_text("".join(json.dumps(r) + "\n" for r in old))
    before = live.read_bytes()

    changed = parse_config({**CONFIG, "pipelines": {**CONFIG["pipelines"], "a": {"registrar": "icp"}}})
    executor = Fake()
    counts = run_bench(changed, tmp_path, executor, progress=False)
    # unknown configuration: kept and counted as done (even though a's registrar changed), only the missing one runs
    assert executor.ran == [("b", 1)] and counts["skipped"] == 3 and counts["changed"] == 0
    assert live.read_bytes().startswith(before) and keys_of(live) == sorted(("p", q, t) for q in "ab" for t in (0, 1))
    assert not (tmp_path / "results.stale.jsonl").exists()


def test_stale_records_are_archived_once_even_after_a_crash(tmp_path, monkeypatch):
    config = parse_config(CONFIG)
    run_bench(config, tmp_path, Fake(), progress=False)
    live = tmp_path / "results.jsonl"
    first = live.read_text()
    changed = parse_config({**CONFIG, "bench": {"trials": 2, "seed": 1}})  # the seed changes every task
    real = results_file.write_bytes_atomically

    def crash_on_live_file(path, data, permissions=None):
        if path.name == results_file.RESULTS:
            raise OSError(28, "No space left on device", str(path))
        real(path, data, permissions)

    monkeypatch.setattr(results_file, "write_bytes_atomically", crash_on_live_file)
    with pytest.raises(OSError):
        run_bench(changed, tmp_path, Fake(), progress=False)
    assert live.read_text() == first  # archived, but the live file is as it was
    monkeypatch.setattr(results_file, "write_bytes_atomically", real)
    executor = Fake()
    counts = run_bench(changed, tmp_path, executor, progress=False)
    assert counts["changed"] == 4 and len(executor.ran) == 4 and counts["skipped"] == 0
    assert (tmp_path / "results.stale.jsonl").read_text() == first  # each line once
    prints = set(fingerprints(changed).values())
    assert {json.loads(line)["fingerprint"] for line in live.read_text().splitlines()} <= prints


def test_a_stale_task_with_duplicate_lines_moves_whole_and_other_duplicates_stay(tmp_path):
    config = parse_config(CONFIG)
    run_bench(config, tmp_path, Fake(), progress=False)
    live = tmp_path / "results.jsonl"
    lines = live.read_text().splitlines(keepends=True)
    a0 = next(line for line in lines if json.loads(line)["pipeline"] == "a" and json.loads(line)["trial"] == 0)
    b0 = next(line for line in lines if json.loads(line)["pipeline"] == "b" and json.loads(line)["trial"] == 0)
    live.write_text(a0 + b0 + "".join(lines))  # an older folder: a task recorded twice
    changed = parse_config({**CONFIG, "pipelines": {**CONFIG["pipelines"],
                                                    "a": {"registrar": "icp(max_iterations=9)"}}})
    executor = Fake()
    counts = run_bench(changed, tmp_path, executor, progress=False)
    assert sorted(executor.ran) == [("a", 0), ("a", 1)] and counts["changed"] == 2
    a1 = next(line for line in lines if json.loads(line)["pipeline"] == "a" and json.loads(line)["trial"] == 1)
    assert (tmp_path / "results.stale.jsonl").read_text() == a0 + a0 + a1  # every line of the task, in order
    assert lines_of(live, "b").count(b0) == 2  # not stale: --retry-failed's business, not this archive's


def test_a_config_changed_back_and_forth_keeps_every_version(tmp_path):
    path, out = tmp_path / "c.toml", tmp_path / "out"
    versions = ["# one\n" + TINY, "# two\n" + TINY, "# one\n" + TINY]
    for text in versions:
        path.write_text(text)
        run_bench(load_config(path), out, Fake(), progress=False)
    assert (out / "config.toml").read_text() == versions[2]
    assert [(out / f"config.{n}.toml").read_text() for n in (1, 2)] == versions[:2]
    run_bench(load_config(path), out, Fake(), progress=False)
    assert sorted(f.name for f in out.glob("config*.toml")) == ["config.1.toml", "config.2.toml", "config.toml"]


# --------------------------------------------------------------------------- what the fingerprint covers

def _print(**edits):
    pipelines = edits.pop("pipelines", {"a": {}})
    return fingerprint(parse_config({**CONFIG, "pipelines": pipelines, **edits}), "p", "a")


def test_defaults_and_spellings_do_not_change_a_fingerprint():
    plain = _print(pipelines={"a": {"registrar": "icp"}})
    assert plain == _print(pipelines={"a": {"registrar": "icp(max_iterations=30)"}})  # the default, spelt out
    assert plain == _print(pipelines={"a": {"registrar": {"name": "icp-point-to-point"}}})  # an alias
    assert plain == _print(pipelines={"a": {"registrar": "icp", "sampler": "identity", "index": "warm-kdtree"}})
    voxel = _print(pipelines={"a": {"sampler": "voxel(size=1)"}})
    assert voxel == _print(pipelines={"a": {"sampler": "voxel(size=1.0)"}})  # an integer for a float
    assert (_print(pipelines={"a": {"sampler": "random(n=5, ratio=None)"}})
            == _print(pipelines={"a": {"sampler": {"name": "random", "n": 5}}}))
    assert _print() == _print(bench={"trials": 7, "time_limit_s": 5})  # per-invocation settings, not the task's
    assert _print() == _print(pipelines={"a": {"registrar": "icp-plane"}})  # the default registrar, named


@pytest.mark.parametrize("edits", [
    {"pipelines": {"a": {"registrar": "icp(max_iterations=31)"}}},
    {"pipelines": {"a": {"index": "kdtree"}}},
    {"pipelines": {"a": {"target_sampler": "random(n=50)"}}},
    {"bench": {"seed": 1}},
    {"bench": {"success": {"rotation_deg": 2.0}}},
    {"bench": {"success": {"translation_rel": 0.5}}},
    {"problems": [{"name": "p", "dataset": "x.ply", "rotation_deg": 16}]},
    {"problems": [{"name": "p", "dataset": "y.ply"}]},
    {"problems": [{"name": "p", "dataset": "x.ply", "outliers": 0.1}]},
    {"problems": [{"name": "p", "dataset": "x.ply", "base_sampler": "random(n=10)"}]},
])
def test_what_decides_a_result_changes_the_fingerprint(edits):
    assert _print(**edits) != _print()


def test_a_base_sampler_is_resolved_too():
    a = _print(problems=[{"name": "p", "dataset": "x.ply", "base_sampler": "random(n=10)"}])
    b = _print(problems=[{"name": "p", "dataset": "x.ply", "base_sampler": "random(n=10, ratio=None, seed=None)"}])
    assert a == b


def test_an_unknown_component_still_has_a_fingerprint():
    a = _print(pipelines={"a": {"registrar": "no-such-registrar(x=1)"}})
    assert a != _print(pipelines={"a": {"registrar": "no-such-registrar(x=2)"}}) and len(a) == 16
