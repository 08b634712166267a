"""Hostile input to `regpipe bench` and `regpipe report`: one line, exit status 2, nothing lost, no NaN in JSON."""

import json
import math
import time

import numpy as np
import pytest
from regpipe.testing import run_cli

from regpipe import InputError, SpecError
from regpipe.bench import results as results_file
from regpipe.bench import run_bench
from regpipe.bench.config import MAX_TASKS, parse_config
from regpipe.bench.executors import DaskExecutor
from regpipe.bench.task import payload, run_task, tasks_of
from regpipe.record import RunRecord
from regpipe.result import json_safe

PIPELINE = '[pipelines.a]\nsampler = "random(n=100)"\nregistrar = "icp(max_iterations=3)"\n'


def strict_json(line: str):
    """json.loads that refuses NaN and Infinity, as any other JSON reader would."""
    def refuse(name):
        raise AssertionError(f"{name} in JSON output")

    return json.loads(line, parse_constant=refuse)


def write_config(tmp_path, problem: str, bench: str = "trials = 1", name: str = "c.toml"):
    path = tmp_path / name
    path.write_text(f"[bench]\n{bench}\n[[problems]]\n{problem}\n{PIPELINE}")
    return path


def error_line(done) -> str:
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    return done.stderr.rstrip("\n")


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("clouds") / "blob.xyz"
    np.savetxt(path, np.random.default_rng(0).normal(size=(200, 3)))
    return path


@pytest.fixture(scope="module")
def good_record(cloud_file):
    """A real record of a finished task, the base of the malformed ones."""
    config = parse_config({"bench": {"trials": 1}, "problems": [{"name": "p", "dataset": str(cloud_file)}],
                           "pipelines": {"a": {"registrar": "icp(max_iterations=3)"}}})
    record = run_task(payload(config, tasks_of(config)[0]))
    assert record["status"] == "ok" and record["history"]
    return record


# --------------------------------------------------------------------------- 1: non-finite values in records

def test_finite_nulls_every_non_finite_float_however_nested():
    record = {"a": math.inf, "b": [1.0, math.nan, {"c": -math.inf, "d": (2, math.nan)}], "e": "inf", "f": 3, "g": None}
    assert json_safe(record) == {"a": None, "b": [1.0, None, {"c": None, "d": [2, None]}], "e": "inf", "f": 3, "g": None}


@pytest.mark.slow
def test_identical_points_are_recorded_with_nulls_and_the_sweep_goes_on(tmp_path):
    # one point 50 times: the target diagonal is 0, so every relative translation error is inf (or nan)
    np.savetxt(tmp_path / "same.xyz", np.ones((50, 3)))
    config = write_config(tmp_path, f'name = "same"\ndataset = "{tmp_path / "same.xyz"}"')
    out = tmp_path / "o"
    done = run_cli("bench", str(config), "--out", str(out), "--workers", "1", "--no-progress")
    assert done.returncode == 0, done.stderr
    (line,) = (out / "results.jsonl").read_text().splitlines()
    record = strict_json(line)
    assert record["status"] == "ok" and record["translation_error_rel"] is None
    assert record["history"] and all(h["translation_error_rel"] is None for h in record["history"])
    again = run_cli("bench", str(config), "--out", str(out), "--workers", "1", "--no-progress")  # resume passes it
    assert again.returncode == 0 and (out / "results.jsonl").read_text() == line + "\n", again.stderr


def test_runner_nulls_non_finite_values_whatever_the_executor(tmp_path, good_record):
    class Leaky:  # an executor whose records carry NaN and Infinity (a plugin's notes, an old worker, ...)
        def map(self, payloads, on_result):
            for p in payloads:
                on_result({**good_record, **p["task"], "fitness": math.nan,
                           "timings": {**good_record["timings"], "total_s": math.inf}})

    config = parse_config({"bench": {"trials": 2}, "problems": [{"name": "p", "dataset": "x.ply"}],
                           "pipelines": {"a": {}}})
    assert run_bench(config, tmp_path, Leaky(), progress=False)["ok"] == 2
    records = [strict_json(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [(r["trial"], r["fitness"], r["timings"]["total_s"]) for r in records] == [(0, None, None), (1, None, None)]


def test_a_translation_of_1e300_diagonals_is_refused(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "far"\ndataset = "stanford-bunny"\ntranslation_rel = 1e300')
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--no-progress")
    assert error_line(done) == (f"regpipe: error: {config}: problems[0].translation_rel: must lie in [0, 1e+06], "
                                "got 1e+300")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("key", ["translation_rel", "noise_rel"])
def test_diagonal_multiples_are_bounded_at_a_million(key):
    problem = {"name": "p", "dataset": "stanford-bunny"}
    parse_config({"problems": [{**problem, key: 1e6}], "pipelines": {"a": {}}})
    with pytest.raises(SpecError, match=rf"problems\[0\]\.{key}: must lie in \[0, 1e\+06\]"):
        parse_config({"problems": [{**problem, key: 1.5e6}], "pipelines": {"a": {}}})
    with pytest.raises(SpecError, match=r"problems\[0\]\.init_translation_rel: must lie in \[0, 1e\+06\]"):
        parse_config({"problems": [{"name": "s", "type": "scan-pairs", "pairs": [], "init_translation_rel": [0, 2e6]}],
                      "pipelines": {"a": {}}})


# --------------------------------------------------------------------------- 2, 3: limits of a sweep

def test_time_limit_is_bounded(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "c"\ndataset = "stanford-bunny"', "trials = 1\ntime_limit_s = 3e6")
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--no-progress")
    assert error_line(done) == f"regpipe: error: {config}: bench.time_limit_s: must be at most 1e+06 s, got 3000000.0"
    ok = parse_config({"bench": {"time_limit_s": 1e6}, "problems": [{"name": "p", "dataset": "x"}],
                       "pipelines": {"a": {}}})
    assert ok.time_limit_s == 1e6


def test_too_many_trials_in_the_config(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "c"\ndataset = "stanford-bunny"', "trials = 1000000000")
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--no-progress")
    assert error_line(done) == (f"regpipe: error: {config}: bench.trials: 1 problems x 1 pipelines x 1000000000 trials "
                                f"= 1000000000 tasks; a sweep has at most {MAX_TASKS}")


def test_too_many_trials_on_the_command_line(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "c"\ndataset = "stanford-bunny"')
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--trials", "1000000000", "--no-progress")
    assert error_line(done) == ("regpipe: error: too many tasks: 1 problems x 1 pipelines x 1000000000 trials = "
                                f"1000000000 tasks; a sweep has at most {MAX_TASKS} (lower bench.trials or --trials)")
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_the_task_limit_counts_problems_times_pipelines_times_trials():
    def config(trials):
        problems = [{"name": f"p{i}", "dataset": "x"} for i in range(4)]
        return parse_config({"bench": {"trials": trials}, "problems": problems, "pipelines": {"a": {}, "b": {}}})

    assert config(MAX_TASKS // 8).trials == MAX_TASKS // 8  # exactly the limit (the list itself is not built here)
    with pytest.raises(SpecError, match="bench.trials: 4 problems x 2 pipelines x 125001 trials = 1000008 tasks"):
        config(MAX_TASKS // 8 + 1)


def test_outliers_are_capped(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "c"\ndataset = "stanford-bunny"\noutliers = 0.999999')
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--no-progress")
    assert error_line(done) == f"regpipe: error: {config}: problems[0].outliers: must lie in [0, 0.99], got 0.999999"
    ok = parse_config({"problems": [{"name": "p", "dataset": "x", "outliers": 0.99}], "pipelines": {"a": {}}})
    assert ok.problems[0].outliers == 0.99


# --------------------------------------------------------------------------- 4: malformed records

def edited(record, **changes):
    return json.dumps({**record, **changes})


MALFORMED = [
    (lambda r: '{"problem": "p", "pipeline": "a", "trial": 0}', "no key 'status'"),
    (lambda r: '{"problem": 1, "pipeline": null, "trial": "x", "status": 5}', "problem must be a string, got 1"),
    (lambda r: json.dumps({k: v for k, v in r.items() if k != "success"}), "no key 'success'"),
    (lambda r: edited(r, trial=-1), "trial must be an integer >= 0, got -1"),
    (lambda r: edited(r, trial=True), "trial must be an integer >= 0, got true"),
    (lambda r: edited(r, status="done"), 'status must be one of ok, timeout, error, got "done"'),
    (lambda r: edited(r, success="yes"), 'success must be true or false, got "yes"'),
    (lambda r: edited(r, timings=None), "timings must be an object of numbers, got null"),
    (lambda r: edited(r, timings={"total_s": "1"}), 'timings must be an object of numbers, got {"total_s": "1"}'),
    (lambda r: json.dumps({k: v for k, v in r.items() if k != "timings"}), "no key 'timings'"),
    (lambda r: edited(r, history="x"), 'history must be an array, got "x"'),
    (lambda r: edited(r, history=[1, 2]), "history[0] must be an object, got 1"),
    (lambda r: edited(r, history=[{"iteration": 0}]), "history[0]: no key 'elapsed_s'"),
    (lambda r: edited(r, history=[{**r["history"][0], "rotation_error_deg": []}]),
     "history[0].rotation_error_deg must be an angle of 0 to 180 degrees or null, got []"),
    (lambda r: edited(r, rotation_error_deg="abc"),
     'rotation_error_deg must be an angle of 0 to 180 degrees or null, got "abc"'),
    (lambda r: edited(r, iterations=10 ** 400), "iterations must be a number or null, got 1000000000"),
    (lambda r: "[1, 2]", "expected an object, got [1, 2]"),
]


def skipped_line(done) -> str:
    """The report's one warning: a line of results.jsonl it left out (the report itself is written, exit 0)."""
    assert done.returncode == 0, (done.returncode, done.stderr)
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.mark.parametrize("make, problem", MALFORMED)
def test_report_names_the_line_of_a_malformed_record(tmp_path, good_record, make, problem, run_main):
    (tmp_path / "results.jsonl").write_text(json.dumps(good_record) + "\n" + make(good_record) + "\n")
    done = run_main("report", str(tmp_path))
    assert skipped_line(done).startswith(f"regpipe: warning: skipped {tmp_path}/results.jsonl:2: not a task record "
                                         f"({problem}")
    assert (tmp_path / "report.html").exists()


def test_malformed_records_are_input_errors_of_the_reader(tmp_path, good_record):
    path = tmp_path / "results.jsonl"
    path.write_text(edited(good_record, timings=None) + "\n")
    with pytest.raises(InputError, match=r"results.jsonl:1: not a task record \(timings must be"):
        results_file.read(path)


@pytest.mark.slow
def test_minimal_failed_records_are_fine(tmp_path):
    # a failed task needs only its key, status and success: the summary reads nothing else of it
    (tmp_path / "results.jsonl").write_text(
        '{"problem": "p", "pipeline": "a", "trial": 0, "status": "error", "success": false}\n')
    done = run_cli("report", str(tmp_path))
    assert done.returncode == 0 and done.stderr == "", done.stderr


@pytest.mark.slow
def test_an_undecodable_config_copy_does_not_stop_the_report(tmp_path):
    (tmp_path / "results.jsonl").write_text(
        '{"problem": "p", "pipeline": "a", "trial": 0, "status": "error", "success": false}\n')
    (tmp_path / "config.toml").write_bytes(b"[bench]\ntrials = 1 # \xff\n")
    done = run_cli("report", str(tmp_path))
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert "trials = 1 # \ufffd" in (tmp_path / "report.html").read_text()


def test_undecodable_bytes(tmp_path, run_main):
    (tmp_path / "results.jsonl").write_bytes(b"\xff\xfe\n")
    done = run_main("report", str(tmp_path))
    assert skipped_line(done) == (f"regpipe: warning: skipped {tmp_path}/results.jsonl:1: not UTF-8 text "
                                  "(invalid start byte at byte 0)")


def test_nan_and_infinity_are_not_json(tmp_path, good_record, run_main):
    (tmp_path / "results.jsonl").write_text(json.dumps({**good_record, "fitness": math.nan}) + "\n")
    done = run_main("report", str(tmp_path))
    assert skipped_line(done) == (f"regpipe: warning: skipped {tmp_path}/results.jsonl:1: not a JSON record "
                                  "(NaN is not JSON; records hold null for a non-finite number)")


def test_deeply_nested_json(tmp_path, run_main):
    (tmp_path / "results.jsonl").write_text("[" * 100_000 + "\n")
    done = run_main("report", str(tmp_path))
    assert skipped_line(done) == (f"regpipe: warning: skipped {tmp_path}/results.jsonl:1: not a JSON record "
                                  "(nested too deeply)")


def test_garbage_lines_and_torn_tails_behave_as_before(tmp_path, good_record, run_main):
    path = tmp_path / "results.jsonl"
    whole = json.dumps(good_record) + "\n"
    path.write_text(whole + whole[:40])  # a torn tail: not a finished task, silently left out
    assert results_file.read(path) == [RunRecord.from_dict(good_record)]
    path.write_bytes(whole.encode() + "é".encode()[:1])  # torn inside a UTF-8 character: still a torn tail
    assert results_file.read(path) == [RunRecord.from_dict(good_record)]
    path.write_text(whole + "garbage\n")
    done = run_main("report", str(tmp_path))
    assert skipped_line(done).startswith(f"regpipe: warning: skipped {path}:2: not a JSON record (Expecting value")


def test_bench_stops_at_a_malformed_record_and_keeps_the_file(tmp_path, good_record, cloud_file, run_main):
    # resume reads the same records: the user must look at the line, so nothing runs and nothing is rewritten
    config = write_config(tmp_path, f'name = "p"\ndataset = "{cloud_file}"')
    out = tmp_path / "o"
    out.mkdir()
    text = json.dumps(good_record) + "\n" + edited(good_record, trial=1, history=[1]) + "\n"
    (out / "results.jsonl").write_text(text)
    done = run_main("bench", str(config), "--out", str(out), "--trials", "3", "--workers", "1", "--no-progress")
    assert error_line(done) == (f"regpipe: error: {out}/results.jsonl:2: not a task record "
                                "(history[0] must be an object, got 1)")
    assert (out / "results.jsonl").read_text() == text


# --------------------------------------------------------------------------- 5: scheduler addresses

def test_a_malformed_scheduler_address_fails_fast(tmp_path, run_main):
    config = write_config(tmp_path, 'name = "c"\ndataset = "stanford-bunny"')
    start = time.monotonic()
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--executor", "dask",
                    "--scheduler", "not a url")
    assert error_line(done) == ("regpipe: error: --scheduler 'not a url': not a Dask scheduler address "
                                "(missing port number in address 'not a url'); expected e.g. tcp://HOST:8786")
    assert time.monotonic() - start < 20 and not (tmp_path / "o").exists()


@pytest.mark.parametrize("address, reason", [
    ("", "empty address"),
    ("tcp://host", "missing port number in address 'host'"),
    ("tcp://host:abc", "invalid literal for int() with base 10: 'abc'"),
    ("tcp://host:99999", "port 99999 is not in 1..65535"),
    ("foo://host:1", "unknown address scheme 'foo'"),
])
def test_malformed_scheduler_addresses(address, reason):
    pytest.importorskip("distributed")
    with pytest.raises(SpecError) as caught:
        DaskExecutor(address)
    assert str(caught.value).startswith(f"--scheduler {address!r}: not a Dask scheduler address ({reason}")


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "tcp://127.0.0.1:8786", "tcp://[::1]:8786"])  # tls: needs certificates
def test_well_formed_scheduler_addresses_are_accepted(address):
    pytest.importorskip("distributed")
    assert DaskExecutor(address).scheduler == address  # nothing is contacted until the sweep runs


# --------------------------------------------------------------------------- 6: nothing succeeded

@pytest.mark.slow
def test_a_sweep_where_every_task_fails_prints_no_warnings(tmp_path):
    config = write_config(tmp_path, f'name = "gone"\ndataset = "{tmp_path / "missing.xyz"}"', "trials = 2")
    out = tmp_path / "o"
    done = run_cli("bench", str(config), "--out", str(out), "--workers", "1", "--no-progress")
    assert done.returncode == 1 and done.stderr == "", done.stderr  # errored tasks: exit 1, said in the last line
    assert done.stdout.rstrip("\n").rsplit("\n", 1)[-1].startswith(f"2 tasks errored: see {out}/results.jsonl")
    assert all(strict_json(line)["status"] == "error" for line in (out / "results.jsonl").read_text().splitlines())
    again = run_cli("report", str(out))
    assert again.returncode == 0 and again.stderr == "", again.stderr
    assert (out / "convergence_gone.png").exists()


@pytest.mark.slow  # a bench sweep
def test_a_whole_last_record_without_its_newline_is_kept(tmp_path):
    """Only the newline of the last record was lost: report counts it and bench keeps it (ending the line)."""
    from regpipe.bench.config import load_config
    from regpipe.bench.executors import LocalExecutor

    config = load_config(write_config(tmp_path, 'name = "b"\ndataset = "stanford-bunny"', "trials = 3"))
    out = tmp_path / "out"
    run_bench(config, out, LocalExecutor(workers=1), progress=False)
    path = out / "results.jsonl"
    whole = path.read_bytes()
    path.write_bytes(whole[:-1])  # the final newline gone
    assert len(results_file.read(path)) == whole.count(b"\n") == 3
    run_bench(config, out, LocalExecutor(workers=1), progress=False)  # resumes: nothing to run, nothing lost
    assert path.read_bytes() == whole
    path.write_bytes(whole[:-10])  # a record cut short: still cut off
    results_file.repair(path)
    assert path.read_bytes().count(b"\n") == 2 and whole.startswith(path.read_bytes())


@pytest.mark.slow  # a bench sweep
def test_a_full_disk_while_recording_names_the_file_and_keeps_it_whole(tmp_path, monkeypatch, capsys):
    import errno
    import os

    from regpipe import cli

    config = write_config(tmp_path, 'name = "b"\ndataset = "stanford-bunny"', "trials = 2")
    out = tmp_path / "out"
    bench = ["bench", str(config), "--out", str(out), "--workers", "1", "--no-progress"]
    assert cli.main([*bench, "--trials", "1"]) == 0
    results = out / "results.jsonl"
    before = results.read_bytes()
    real_write = os.write

    def full(fd, data):  # half a record goes down, then the disk is full
        if data.startswith(b'{"problem"'):
            real_write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", full)
    capsys.readouterr()
    code = cli.main(bench)
    monkeypatch.setattr(os, "write", real_write)
    error = capsys.readouterr().err
    assert code == 2 and f"{results}: No space left on device" in error, error
    assert results.read_bytes() == before  # the half record was taken back
