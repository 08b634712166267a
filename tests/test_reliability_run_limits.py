"""``regpipe run`` against native crashes, endless loops and signals (issue 26, items 2 and 4).

A pipeline with a plugin's part runs in a child process: a segfault or an abort there is one line naming the
part, exit status 2.  ``--time-limit`` stops any run.  regpipe's own compiled loops return to the interpreter
often enough (RANSAC in batches, brute-force queries in bounded batches) that Ctrl-C and SIGTERM end even a
RANSAC of 2^62 iterations (how soon: benchmarks/isolation_costs.py).
"""

import json
import signal
import subprocess
import time

import numpy as np
import pytest

from regpipe import datasets
from regpipe.builtins.coarse import ransac
from regpipe.testing.cli import cli, run_all

from test_reliability_inputs import error_line, hostile_env

ENDLESS = "fpfh-ransac(max_iterations=4611686018427387904, confidence=0.9999999999999999)"
SCAN = "dataset:stanford-bunny-scans/bun045"


@pytest.fixture(scope="module")
def noise(tmp_path_factory) -> str:
    """Uniform noise in the Bunny's box: FPFH matches with no inliers, so RANSAC never reaches its confidence."""
    points = datasets.load("stanford-bunny-scans/bun000").points
    path = tmp_path_factory.mktemp("noise") / "noise.npy"
    np.save(path, np.random.default_rng(1).uniform(points.min(0), points.max(0), size=(20000, 3)))
    return str(path)


def test_ransac_in_batches_draws_what_one_call_draws(monkeypatch):
    rng = np.random.default_rng(5)
    src = rng.normal(size=(300, 3))
    dst = src + rng.normal(scale=0.05, size=src.shape)
    dst[15:] = rng.normal(size=dst[15:].shape)  # 95% outliers: the confidence is never reached
    stage = ransac.FPFHRansac(max_iterations=3000, confidence=0.9999999999999999, seed=7)
    whole = stage.estimate(src, dst, 0.1)
    monkeypatch.setattr(ransac, "BATCH_WORK", 7 * len(src))  # 7 samples a call: 429 calls
    batched = stage.estimate(src, dst, 0.1)
    for a, b in zip(whole, batched):
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b
    assert whole[3] == 3000  # every iteration ran: the batches carried the state across 429 calls


@pytest.mark.slow
def test_cli_native_crashes_and_time_limits(noise):
    env = hostile_env("hostile-at-run")
    cases = {
        "segfault": ["run", noise, noise, "--registrar", "run-segfault"],
        "abort": ["run", noise, noise, "--registrar", "run-abort", "--json"],
        "limit": ["run", SCAN, noise, "--coarse", ENDLESS, "--time-limit", "5"],
        "limit-bad": ["run", SCAN, noise, "--time-limit", "0"],
        "unpicklable": ["run", noise, noise, "--registrar", "run-unpicklable", "--json"],
        "unpicklable-limit": ["run", noise, noise, "--registrar", "run-unpicklable", "--time-limit", "60"],
    }
    done = run_all({name: cli(*args, env=env) for name, args in cases.items()}, timeout=120)  # a hang fails here
    assert error_line(done["segfault"]) == ("registrar Segfaults (regpipe_hostile) crashed (SIGSEGV): its native "
                                            "code failed on this input or these parameters")
    assert error_line(done["abort"]).startswith("registrar Aborts (regpipe_hostile) crashed (SIGABRT)")
    assert done["abort"].stdout == ""
    assert error_line(done["limit"]) == ("the run took longer than --time-limit 5 s and was stopped (warm-up and "
                                         "compiling included)")
    assert "--time-limit: expected seconds, a finite number > 0, got '0'" in done["limit-bad"].stderr
    # a part that cannot be sent to a child runs here, said; with --time-limit it cannot run at all
    assert done["unpicklable"].returncode == 0 and json.loads(done["unpicklable"].stdout)["status"] == "ok"
    assert "without crash isolation: its parts cannot be sent to a child process" in done["unpicklable"].stderr
    assert "--time-limit runs the pipeline in a child process, and its parts cannot be sent" in \
        error_line(done["unpicklable-limit"])


@pytest.mark.slow
@pytest.mark.parametrize("signum, code, line", [(signal.SIGINT, 130, "regpipe: interrupted"),
                                                (signal.SIGTERM, 143, "regpipe: terminated")])
@pytest.mark.parametrize("where", ["in-process", "child"])
def test_signals_end_an_endless_ransac(noise, signum, code, line, where):
    # how soon is measured by benchmarks/isolation_costs.py; here: that it ends at all (it ran on for ever before)
    args = ["run", SCAN, noise, "--coarse", ENDLESS] + (["--time-limit", "600"] if where == "child" else [])
    command, env = cli(*args)
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(8)  # loading, warming up, then deep in RANSAC
    assert process.poll() is None, process.stderr.read()
    process.send_signal(signum)
    _, err = process.communicate(timeout=60)  # still running by then: TimeoutExpired fails the test
    assert (process.returncode, err.strip().splitlines()[-1]) == (code, line)
