"""regpipe's default pipeline on small clouds, where fixed and per-iteration costs decide: time a run, per iteration.

    python benchmarks/small_clouds.py [--repeats 40] [--root CHECKOUT ...]

PCL's bun0.pcd -> bun4.pcd (397 -> 361 points; DIR as in benchmarks/defaults_real.py) and benchmarks/lidar_rings.py's
voxelised pair (9,580 points), ``Pipeline().run(source, target)`` after a warm-up: the median wall time of the call,
of its registration stage, the iterations, the time per iteration, the stop reason and the final rmse.  With
``--root`` (repeatable), each regpipe checkout (its compiled kernels built in place) is timed in a process of its
own, in turn, twice: e.g. ``git worktree add /tmp/before REV`` and ``--root /tmp/before --root .`` compares a change
with what came before it, on the same machine and load.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def measure(repeats: int, data: Path) -> None:
    from regpipe import runtime

    runtime.configure()
    import numpy as np

    import regpipe

    sys.path.insert(0, str(HERE))
    import lidar_rings

    cases = {"pcl-bunny": (regpipe.read_cloud(data / "pcl-bunny" / "bun0.pcd").points,
                           regpipe.read_cloud(data / "pcl-bunny" / "bun4.pcd").points)}
    source, target, _ = lidar_rings.pair()
    cases["lidar-voxel"] = tuple(c.points for c in lidar_rings.voxelised(source, target))
    pipeline = regpipe.Pipeline()
    print(f"regpipe at {Path(regpipe.__file__).parent}")
    for name, (s, t) in cases.items():
        pipeline.run(s, t)
        total, register = [], []
        for _ in range(repeats):
            began = time.perf_counter()
            report = pipeline.run(s, t)
            total.append(time.perf_counter() - began)
            register.append(report.timings.register_s)
        result = report.result
        print(f"  {name}: run {np.median(total) * 1e3:.2f} ms, registration {np.median(register) * 1e3:.2f} ms, "
              f"{result.iterations} iterations, {np.median(register) / max(result.iterations, 1) * 1e6:.0f} us each, "
              f"{result.stop_reason}, rmse {result.inlier_rmse:.6g}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--root", action="append", type=Path, help="a regpipe checkout to time (repeatable)")
    parser.add_argument("--data", type=Path,
                        default=Path(os.environ.get("REGPIPE_REAL_DATA") or HERE.parents[1] / "shared" / "data" / "real"))
    parser.add_argument("--here", action="store_true", help=argparse.SUPPRESS)  # a child: measure this process
    args = parser.parse_args()
    if args.here or not args.root:
        measure(args.repeats, args.data)
        return 0
    for _ in range(2):  # in turn, twice: a drifting load falls on each alike
        for root in args.root:
            env = {**os.environ, "PYTHONPATH": str(root.resolve())}
            subprocess.run([sys.executable, __file__, "--here", "--repeats", str(args.repeats), "--data", str(args.data)],
                           env=env, check=True, cwd=root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
