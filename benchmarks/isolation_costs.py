"""What the reliability guards cost and how soon signals act: every figure of docs/benchmarks.md's "What the guards cost", rerunnable.

    python benchmarks/isolation_costs.py             # all four, warm cache, then the child cost on a cold cache
    python benchmarks/isolation_costs.py --only laz  # one of: child, laz, signals, answers

- child: ``regpipe run`` in the command's process against the same run in its child (``--time-limit``, as a
  plugin's part sends it there), alternating, on PCL's bunny scans and the Bunny's scans 45 -> 0; median wall of
  each and their ratio.  Then once each with an empty NUMBA_CACHE_DIR (a new user's first run: compiling included).
- laz: a published LAZ file (laspy's autzen_trim.laz, 110,000 points) decoded in this process and in the memory-
  limited child, alternating; medians and ratio.
- signals: the endless RANSAC (confidence never reached on a noise target) interrupted by SIGINT and SIGTERM after
  8 s, in-process and in the child: seconds from the signal to the exit.
- answers: ``kit.index_checks.checked_answer`` on 400 points for a built-in index (not checked against the bound)
  and for a plugin's (checked): microseconds per call.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get("REGPIPE_REAL_DATA") or ROOT.parent / "shared" / "data" / "real")
ENDLESS = "fpfh-ransac(max_iterations=4611686018427387904, confidence=0.9999999999999999)"
SCANS = ("dataset:stanford-bunny-scans/bun045", "dataset:stanford-bunny-scans/bun000")


def _wall(args, env=None) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "regpipe", *args], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env={**os.environ, **(env or {})})
    return time.perf_counter() - start


def child(rounds: int) -> None:
    pairs = {"pcl bunny 4 -> 0": (str(REAL / "pcl-bunny" / "bun4.pcd"), str(REAL / "pcl-bunny" / "bun0.pcd")),
             "bunny scans 45 -> 0": SCANS}
    for name, (source, target) in pairs.items():
        run = ["run", source, target, "--coarse", "fpfh-gnc"]
        _wall(run)  # the kernels compiled and cached first
        here, there = [], []
        for _ in range(rounds):
            here.append(_wall(run))
            there.append(_wall(run + ["--time-limit", "600"]))
        a, b = statistics.median(here), statistics.median(there)
        print(f"child, {name}: in-process {a:.2f} s, in the child {b:.2f} s (median of {rounds}), ratio {b / a:.2f}")
    with tempfile.TemporaryDirectory() as cold_a, tempfile.TemporaryDirectory() as cold_b:
        run = ["run", *SCANS, "--coarse", "fpfh-gnc"]
        a = _wall(run, {"NUMBA_CACHE_DIR": cold_a})
        b = _wall(run + ["--time-limit", "600"], {"NUMBA_CACHE_DIR": cold_b})
        print(f"child, cold cache (compiling included), bunny scans: in-process {a:.2f} s, in the child {b:.2f} s, "
              f"ratio {b / a:.2f}")


def laz(rounds: int) -> None:
    from regpipe.io import las_decoder

    path = REAL / "readers" / "laspy" / "autzen_trim.laz"
    count = len(las_decoder.decode(path))  # laspy imported, the file cached
    here, there = [], []
    for _ in range(rounds):
        start = time.perf_counter()
        a = las_decoder.decode(path)
        here.append(time.perf_counter() - start)
        start = time.perf_counter()
        b = las_decoder.decode_in_child(path, count * 34)  # its point records are 34 bytes
        there.append(time.perf_counter() - start)
        assert np.array_equal(a, b)
    a, b = statistics.median(here), statistics.median(there)
    print(f"laz, {path.name} ({count} points): in-process {a:.3f} s, in the child {b:.3f} s "
          f"(median of {rounds}), {b - a:.2f} s more")


def signals() -> None:
    from regpipe import datasets

    points = datasets.load("stanford-bunny-scans/bun000").points
    with tempfile.TemporaryDirectory() as folder:
        noise = Path(folder) / "noise.npy"
        np.save(noise, np.random.default_rng(1).uniform(points.min(0), points.max(0), size=(20000, 3)))
        for where, extra in (("in-process", []), ("child", ["--time-limit", "600"])):
            for signum in (signal.SIGINT, signal.SIGTERM):
                process = subprocess.Popen([sys.executable, "-m", "regpipe", "run", SCANS[0], str(noise), "--coarse",
                                            ENDLESS, *extra], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                time.sleep(8)
                process.send_signal(signum)
                sent = time.perf_counter()
                try:
                    code = process.wait(60)
                    print(f"signals, {where}: {signum.name} -> exit {code} after {time.perf_counter() - sent:.2f} s")
                except subprocess.TimeoutExpired:
                    process.kill()
                    print(f"signals, {where}: {signum.name} -> still running after 60 s")


def answers(calls: int = 20000) -> None:
    from regpipe.indexes import WarmKDTree
    from regpipe.kit.index_checks import checked_answer
    from regpipe.plugin_calls import GuardedIndex

    points = np.random.default_rng(0).normal(size=(400, 3))
    built = WarmKDTree().build(points)
    distances, rows = built.query(points + 0.01, 0.5)
    for name, index in (("built-in", built), ("plugin's (checked)", GuardedIndex(built, WarmKDTree()))):
        for _ in range(500):
            checked_answer(index, distances, rows, 400, 0.5)
        start = time.perf_counter()
        for _ in range(calls):
            checked_answer(index, distances, rows, 400, 0.5)
        print(f"answers, {name} index, 400 points: {(time.perf_counter() - start) / calls * 1e6:.1f} us a call")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("child", "laz", "signals", "answers"))
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    for name in ("answers", "laz", "child", "signals"):
        if args.only in (None, name):
            {"child": lambda: child(args.rounds), "laz": lambda: laz(args.rounds), "signals": signals,
             "answers": answers}[name]()


if __name__ == "__main__":
    main()
