"""End-to-end point-to-point ICP on the Stanford Dragon: regpipe's built-in indexes against Open3D.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/icp_dragon.py [--quick] [--repeats 3]
        [--indexes warm-kdtree,kdtree,delaunay,brute] [--brute-budget 120] [--json out.json]

The problem: the full Dragon (437,645 points) against a copy of itself moved by
15 degrees about a random axis and 2% of its diagonal, 30 iterations of
point-to-point ICP, maximum correspondence distance 10% of the diagonal, every
other stopping rule off.  Times are end to end: index build plus registration
for regpipe, ``registration_icp`` (which builds its own KD-tree) for Open3D.
The query stage of each iteration is timed on its own.  Numba kernels are
compiled before timing.  regpipe and Open3D alternate, ``--repeats`` times.
Brute force runs for as many iterations as ``--brute-budget`` seconds allow
and reports its real per-iteration time.  ``--quick`` uses the bundled Bunny.

Open3D is needed only here (``pip install open3d libusb-package``); its import
needs libusb-1.0, which libusb-package ships and is loaded first.
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import json
import os
import sys
import time

import numpy as np

import regpipe
from regpipe.metrics import pose_error

ITERATIONS = 30


class BudgetSpent(Exception):
    pass


class TimedIndex:
    """Wraps a built index: times each query; optionally stops the run once a time budget is spent."""

    def __init__(self, inner, budget_s: float | None = None):
        self.inner = inner
        self.budget_s = budget_s
        self.query_s: list[float] = []
        self.started = None

    def query(self, points, max_distance=None, hint=None):
        if self.budget_s is not None and self.started is not None:
            if time.perf_counter() - self.started > self.budget_s:
                raise BudgetSpent
        self.started = self.started or time.perf_counter()
        start = time.perf_counter()
        out = self.inner.query(points, max_distance, hint=hint)
        self.query_s.append(time.perf_counter() - start)
        return out


def problem(cloud: regpipe.PointCloud):
    rng = np.random.default_rng(1)
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    truth = regpipe.RigidTransform.from_rotvec(
        np.deg2rad(15.0) * axis / np.linalg.norm(axis), 0.02 * cloud.diagonal * direction / np.linalg.norm(direction)
    )
    return truth, cloud.transformed(truth)


def icp_spec(diagonal: float) -> str:
    return (
        f"icp(max_iterations={ITERATIONS}, max_correspondence_distance={0.1 * diagonal!r}, "
        "relative_rmse=0.0, relative_fitness=0.0, min_motion_rel=0.0)"
    )


def run_regpipe(source, target, truth, spec: str, budget_s: float | None = None) -> dict:
    icp = regpipe.create("registrar", icp_spec(target.diagonal))
    start = time.perf_counter()
    index = TimedIndex(regpipe.create("index", spec).build(target.points), budget_s)
    build_s = time.perf_counter() - start
    try:
        result = icp.register(source, target, regpipe.RigidTransform.identity(), index)
    except BudgetSpent:
        total = time.perf_counter() - start
        return {"index": spec, "complete": False, "build_s": build_s, "queries": len(index.query_s),
                "query_s": index.query_s, "total_s": total, "rotation_error_deg": None, "iterations": None}
    total = time.perf_counter() - start
    error = pose_error(result.transform, truth, target.diagonal, source.points.mean(axis=0))
    return {"index": spec, "complete": True, "build_s": build_s, "queries": len(index.query_s),
            "query_s": index.query_s, "total_s": total, "iterations": result.iterations,
            "rotation_error_deg": error.rotation_deg, "translation_error_rel": error.translation_rel}


def load_open3d():
    import ctypes

    import libusb_package

    ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
    import open3d

    return open3d


def run_open3d(o3d, source, target, truth) -> dict:
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(source.points)))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))
    registration = o3d.pipelines.registration
    criteria = registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=ITERATIONS)
    start = time.perf_counter()
    result = registration.registration_icp(
        a, b, 0.1 * target.diagonal, np.eye(4), registration.TransformationEstimationPointToPoint(), criteria
    )
    total = time.perf_counter() - start
    error = pose_error(regpipe.RigidTransform(result.transformation), truth, target.diagonal, source.points.mean(axis=0))
    return {"index": f"open3d {o3d.__version__}", "complete": True, "total_s": total,
            "rotation_error_deg": error.rotation_deg, "translation_error_rel": error.translation_rel}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the bundled Bunny instead of the Dragon")
    parser.add_argument("--repeats", type=int, default=3, help="alternating runs of regpipe's fastest index and Open3D")
    parser.add_argument("--indexes", default="warm-kdtree,kdtree,delaunay,brute", help="regpipe indexes; the first is"
                        " compared with Open3D over the repeats, the others run once")
    parser.add_argument("--brute-budget", type=float, default=120.0, help="seconds of ICP to give brute force")
    parser.add_argument("--no-open3d", action="store_true")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    if args.quick:
        cloud = regpipe.datasets.load("stanford-bunny")
    elif not os.environ.get("REGPIPE_DATA_DIR"):
        parser.error("set REGPIPE_DATA_DIR to the Stanford data (or use --quick)")
    else:
        cloud = regpipe.datasets.load("stanford-dragon")
    truth, target = problem(cloud)
    specs = [s.strip() for s in args.indexes.split(",") if s.strip()]
    o3d = None if args.no_open3d else load_open3d()
    print(f"{len(cloud)} points, {ITERATIONS} iterations, max correspondence distance {0.1 * target.diagonal:.4g}")

    # compile every numba kernel on a small problem first
    small = cloud.select(np.arange(0, len(cloud), max(1, len(cloud) // 2000)))
    small_truth, small_target = problem(small)
    for spec in specs:
        run_regpipe(small, small_target, small_truth, spec)

    runs = []
    for repeat in range(args.repeats):
        runs.append(run_regpipe(cloud, target, truth, specs[0]))
        if o3d is not None:
            runs.append(run_open3d(o3d, cloud, target, truth))
    for spec in specs[1:]:
        runs.append(run_regpipe(cloud, target, truth, spec, args.brute_budget if spec.startswith("brute") else None))

    print(f"\n{'method':<22} {'total s':>9} {'build s':>8} {'query s/iter (first, median, last)':>36} "
          f"{'query s':>8} {'rot. error deg':>15}")
    for run in runs:
        query = run.get("query_s")
        stats = f"{query[0]:8.3f} {np.median(query):8.3f} {query[-1]:8.3f}" if query else ""
        total_query = f"{sum(query):8.3f}" if query else ""
        error = "" if run["rotation_error_deg"] is None else f"{run['rotation_error_deg']:.2e}"
        note = "" if run["complete"] else f"  (stopped by the budget after {run['queries']} queries)"
        build = f"{run['build_s']:8.3f}" if "build_s" in run else ""
        print(f"{run['index']:<22} {run['total_s']:9.3f} {build:>8} {stats:>36} {total_query:>8} {error:>15}{note}")
    if o3d is not None:
        ours = [r["total_s"] for r in runs if r["index"] == specs[0]]
        theirs = [r["total_s"] for r in runs if r["index"].startswith("open3d")]
        print(f"\nregpipe {specs[0]} / Open3D, medians of {args.repeats} alternating runs: "
              f"{np.median(ours):.3f} s / {np.median(theirs):.3f} s = {np.median(ours) / np.median(theirs):.2f}x")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(runs, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
