"""regpipe's default pipeline against Open3D's point-to-point ICP, cloud size by cloud size, in one process.

    python benchmarks/icp_vs_open3d.py [--repeats 5] [--pipelines default,kdtree,warm-kdtree] [--json out.json]
    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/icp_vs_open3d.py   # adds the Dragon sizes

Problems (each 30 iterations, every other stopping rule off on both sides, the
same maximum correspondence distance):

- ``bunny-6k``: the bundled Bunny, 3.5 mm voxels (5,949 points), against a
  copy moved by 15 degrees and 2% of its diagonal; distance 10% of the diagonal;
- ``bun045-bun000``: two real range scans (40k points each, partial overlap)
  from their raw scanner frames; distance 1 cm;
- ``bunny``: the full Bunny (35,947 points), moved as above;
- ``dragon-100k`` and ``dragon``: the Dragon's res2 decimation (100,250) and
  the full Dragon (437,645), moved as above (only with REGPIPE_DATA_DIR).

A regpipe time is the pipeline's index build plus registration (the sampler is
``identity``); Open3D's is ``registration_icp``, which builds its own KD-tree.
Both are warmed up first (regpipe's numba kernels compiled, Open3D's first
call made), then the contenders alternate ``--repeats`` times; the table shows
medians and the ratio to Open3D.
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
from icp_dragon import load_open3d, problem as moved  # the same problem and the same Open3D loading
from regpipe.metrics import pose_error

ITERATIONS = 30


def moved_copy(cloud: regpipe.PointCloud):
    """(source, target, truth): the cloud and its copy moved as in icp_dragon.py (15 degrees, 2% of the diagonal)."""
    truth, target = moved(cloud)
    return cloud, target, truth


def problems(data_dir: bool):
    """(name, source, target, truth, max correspondence distance), smallest first."""
    bunny = regpipe.datasets.load("stanford-bunny")
    small = regpipe.create("sampler", "voxel(size=0.0035)").sample(bunny, np.random.default_rng(0))
    out = [("bunny-6k", *moved_copy(small))]
    a, b = regpipe.datasets.load("stanford-bunny-scans/bun045"), regpipe.datasets.load("stanford-bunny-scans/bun000")
    out.append(("bun045-bun000", a, b, regpipe.datasets.ground_truth("stanford-bunny-scans/bun045",
                                                                      "stanford-bunny-scans/bun000")))
    out.append(("bunny", *moved_copy(bunny)))
    if data_dir:
        out.append(("dragon-100k", *moved_copy(regpipe.read_cloud(
            os.path.join(os.environ["REGPIPE_DATA_DIR"], "dragon_recon", "dragon_vrip_res2.ply")))))
        out.append(("dragon", *moved_copy(regpipe.datasets.load("stanford-dragon"))))
    return [(name, s, t, truth, 0.01 if name.startswith("bun0") else 0.1 * t.diagonal)
            for name, s, t, truth in out]


def icp_spec(distance: float) -> str:
    return (f"icp(max_iterations={ITERATIONS}, max_correspondence_distance={distance!r}, "
            "relative_rmse=0.0, relative_fitness=0.0, min_motion_rel=0.0)")


def run_regpipe(pipeline: regpipe.Pipeline, source, target, truth) -> dict:
    report = pipeline.run(source, target, ground_truth=truth)
    t = report.timings
    return {"seconds": t.index_build_s + t.register_s, "iterations": report.result.iterations,
            "rotation_error_deg": report.error.rotation_deg, "warmup_s": t.warmup_s}


def run_open3d(o3d, source, target, truth, distance: float) -> dict:
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(source.points)))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))
    registration = o3d.pipelines.registration
    criteria = registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=ITERATIONS)
    start = time.perf_counter()
    result = registration.registration_icp(a, b, distance, np.eye(4),
                                           registration.TransformationEstimationPointToPoint(), criteria)
    seconds = time.perf_counter() - start
    error = pose_error(regpipe.RigidTransform(result.transformation), truth, target.diagonal, source.points.mean(axis=0))
    return {"seconds": seconds, "iterations": ITERATIONS, "rotation_error_deg": error.rotation_deg}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--pipelines", default="default,kdtree,warm-kdtree",
                        help="'default' (regpipe.Pipeline's own index) and/or index specs")
    parser.add_argument("--only", default=None, help="comma-separated problem names")
    parser.add_argument("--json", help="write every run here")
    args = parser.parse_args(argv)

    o3d = load_open3d()
    names = [p.strip() for p in args.pipelines.split(",") if p.strip()]
    chosen = problems(bool(os.environ.get("REGPIPE_DATA_DIR")))
    if args.only:
        chosen = [p for p in chosen if p[0] in args.only.split(",")]
    default_index = type(regpipe.Pipeline().index).__name__
    print(f"{ITERATIONS} point-to-point iterations; medians of {args.repeats} alternating runs; "
          f"'default' is regpipe.Pipeline() ({default_index}); Open3D {o3d.__version__}\n")
    print(f"{'problem':<15} {'points':>15} {'pipeline':<12} {'seconds':>9} {'x Open3D':>9} {'iters':>6} "
          f"{'rot. err deg':>13} {'warm-up s':>10}")
    runs = []
    for name, source, target, truth, distance in chosen:
        pipelines = {n: regpipe.Pipeline(registrar=icp_spec(distance)) if n == "default"
                     else regpipe.Pipeline(index=n, registrar=icp_spec(distance)) for n in names}
        warmups = {n: run_regpipe(p, source, target, truth)["warmup_s"] for n, p in pipelines.items()}
        run_open3d(o3d, source, target, truth, distance)
        times: dict[str, list[dict]] = {n: [] for n in [*names, "open3d"]}
        for _ in range(args.repeats):
            for n, pipeline in pipelines.items():
                times[n].append(run_regpipe(pipeline, source, target, truth))
            times["open3d"].append(run_open3d(o3d, source, target, truth, distance))
        reference = float(np.median([r["seconds"] for r in times["open3d"]]))
        for n, results in times.items():
            seconds = float(np.median([r["seconds"] for r in results]))
            last = results[-1]
            warm = f"{warmups[n]:10.2f}" if n in warmups else ""
            print(f"{name:<15} {len(source):>7}/{len(target):<7} {n:<12} {seconds:9.4f} {seconds / reference:9.2f} "
                  f"{last['iterations']:>6} {last['rotation_error_deg']:13.2e} {warm}")
            runs.append({"problem": name, "pipeline": n, "source_points": len(source), "target_points": len(target),
                         "median_s": seconds, "ratio_to_open3d": seconds / reference, "runs": results})
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(runs, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
