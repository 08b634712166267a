"""Ctrl-C and SIGTERM during a sweep: one line from regpipe, no tracebacks, whole records, no workers left."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

CONFIG = """
[bench]
trials = 200
time_limit_s = 60
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
rotation_deg = 10
[pipelines.small]
sampler = "random(n=2000)"
index = "kdtree"
registrar = "icp(max_iterations=20)"
"""


def start_sweep(tmp_path):
    config = tmp_path / "long.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    process = subprocess.Popen(
        [sys.executable, "-m", "regpipe", "bench", str(config), "--out", str(out), "--workers", "2", "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    results = out / "results.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and (not results.exists() or results.read_text().count("\n") < 2):
        if process.poll() is not None:
            pytest.fail(f"the sweep ended early: {process.stderr.read()}")
        time.sleep(0.05)
    return process, results


def group_is_gone(pgid: int, wait_s: float = 10.0) -> bool:
    deadline = time.time() + wait_s
    while time.time() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("signum, to_group, code, line", [
    (signal.SIGINT, True, 130, "regpipe: interrupted"),  # Ctrl-C in a terminal reaches every process
    (signal.SIGTERM, False, 143, "regpipe: terminated"),  # kill PID: the parent alone
])
def test_a_signal_ends_the_sweep_cleanly(tmp_path, signum, to_group, code, line):
    process, results = start_sweep(tmp_path)
    if to_group:
        os.killpg(process.pid, signum)
    else:
        os.kill(process.pid, signum)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == code, stderr
    assert stderr.strip().splitlines() == [line], stderr
    assert group_is_gone(process.pid), "worker processes outlived the sweep"
    data = results.read_bytes()
    assert data.endswith(b"\n")
    records = [json.loads(raw) for raw in data.splitlines()]
    assert records and all(r["status"] == "ok" for r in records)
    runs = [json.loads(raw) for raw in (results.parent / "runs.jsonl").read_text().splitlines()]
    assert runs[-1]["outcome"] == "interrupted"
