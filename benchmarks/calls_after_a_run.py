"""A small search right after a pipeline run, and the same search repeated: why a 400-point cloud's stages cost
more inside a run than timed alone.

    python benchmarks/calls_after_a_run.py [--repeats 300] [--data DIR]

PCL's bun4.pcd (361 points; DIR as in benchmarks/defaults_real.py): warm-kdtree's 2-nearest search of every point
(what the point spacing asks), called 8 times in a row right after each ``Pipeline().run`` on bun0 -> bun4, and
the same 8 calls after a 16 MB numpy operation and after a 2 ms sleep instead of the run: the median microseconds
of each call of the 8. The compiled kernel alone (no Python around it) is timed the same way.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import defaults_real  # this checkout's regpipe first on the path, and the real-data folder


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--data", type=Path, default=defaults_real.default_data())
    args = parser.parse_args()
    from regpipe import runtime

    runtime.configure()
    import numpy as np

    import regpipe

    source = regpipe.read_cloud(args.data / "pcl-bunny" / "bun0.pcd").points
    target = regpipe.read_cloud(args.data / "pcl-bunny" / "bun4.pcd").points
    index = regpipe.create("index", "warm-kdtree").build(target)
    pipeline = regpipe.Pipeline()
    for _ in range(50):
        pipeline.run(source, target)
    distances = np.empty((len(target), 2))
    rows = np.empty((len(target), 2), dtype=np.int64)
    calls = {
        "query_knn(k=2)": lambda: index.query_knn(target, 2),
        "its kernel alone": lambda: index.search.query_knn(target, np.inf, distances, rows, 0, len(target), 0),
    }
    big = np.zeros(2_000_000)
    before = {
        "after a Pipeline().run": lambda: pipeline.run(source, target),
        "after a 16 MB numpy sum": lambda: big.sum(),
        "after a 2 ms sleep": lambda: time.sleep(0.002),
    }
    print(f"{len(target)} points; median microseconds of each of 8 calls in a row, {args.repeats} repeats")
    for call_name, call in calls.items():
        for before_name, first in before.items():
            seconds = []
            for _ in range(args.repeats):
                first()
                row = []
                for _ in range(8):
                    began = time.perf_counter()
                    call()
                    row.append(time.perf_counter() - began)
                seconds.append(row)
            medians = np.median(np.array(seconds), axis=0) * 1e6
            print(f"  {call_name:18s} {before_name:24s} " + " ".join(f"{m:5.0f}" for m in medians), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
