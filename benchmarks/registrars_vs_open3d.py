"""regpipe's icp-plane and gicp against Open3D's point-to-plane ICP and GICP (and small_gicp's GICP), in one process.

    python benchmarks/registrars_vs_open3d.py [--repeats 5] [--only bunny,dragon] [--json out.json]
    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/registrars_vs_open3d.py   # adds the Dragon sizes

Problems: a cloud against its copy moved by 15 degrees and 2% of its diagonal
(benchmarks/icp_dragon.py), 30 iterations, every other stopping rule off on
every side, maximum correspondence distance 10% of the diagonal:
``bunny`` (35,947 points), ``dragon-100k`` (the res2 decimation, 100,250) and
``dragon`` (437,645), the last two with REGPIPE_DATA_DIR; and ``bun045-bun000``
(two real scans, distance 1 cm) for accuracy.

What is timed, from the clouds without normals:
- regpipe: the pipeline's index build (warm-kdtree) plus registration, which
  estimates normals from 20 neighbours (gicp: for both clouds) inside it;
- Open3D point-to-plane: ``estimate_normals(KNN 20)`` on the target plus
  ``registration_icp``; Open3D GICP: ``registration_generalized_icp``, which
  estimates both clouds' covariances from 20 neighbours inside it;
- small_gicp: ``align(..., registration_type="GICP", num_neighbors=20)`` on all cores.
Everything is warmed up first (numba compiled, each library's first call made),
then the contenders alternate ``--repeats`` times; the table shows medians
and each regpipe time as a ratio to Open3D's same method.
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
from icp_dragon import load_open3d, problem as moved
from regpipe.metrics import pose_error

ITERATIONS = 30
NEIGHBOURS = 20


def problems(data_dir: bool):
    """(name, source, target, truth, max correspondence distance)."""
    out = []
    bunny = regpipe.datasets.load("stanford-bunny")
    a, b = regpipe.datasets.load("stanford-bunny-scans/bun045"), regpipe.datasets.load("stanford-bunny-scans/bun000")
    out.append(("bun045-bun000", a, b, regpipe.datasets.relative_pose("bun045", "bun000"), 0.01))
    truth, target = moved(bunny)
    out.append(("bunny", bunny, target, truth, 0.1 * target.diagonal))
    if data_dir:
        for name, cloud in (("dragon-100k", regpipe.read_cloud(os.path.join(
                os.environ["REGPIPE_DATA_DIR"], "dragon_recon", "dragon_vrip_res2.ply"))),
                            ("dragon", regpipe.datasets.load("stanford-dragon"))):
            truth, target = moved(cloud)
            out.append((name, cloud, target, truth, 0.1 * target.diagonal))
    return out


def spec(name: str, distance: float) -> str:
    return (f"{name}(max_iterations={ITERATIONS}, max_correspondence_distance={distance!r}, relative_rmse=0.0, "
            f"relative_fitness=0.0, min_motion_rel=0.0, normal_neighbours={NEIGHBOURS})")


def error_of(matrix, truth, source, target) -> float:
    return pose_error(regpipe.RigidTransform(matrix), truth, target.diagonal, source.points.mean(axis=0)).rotation_deg


def run_regpipe(pipeline: regpipe.Pipeline, source, target, truth) -> dict:
    report = pipeline.run(source, target, ground_truth=truth)
    t = report.timings
    return {"seconds": t.index_build_s + t.register_s, "rotation_error_deg": report.error.rotation_deg,
            "warmup_s": t.warmup_s, "iterations": report.result.iterations}


def run_open3d(o3d, method: str, source, target, truth, distance: float) -> dict:
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(source.points)))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))
    registration = o3d.pipelines.registration
    criteria = registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=ITERATIONS)
    start = time.perf_counter()
    if method == "plane":
        b.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NEIGHBOURS))
        result = registration.registration_icp(a, b, distance, np.eye(4),
                                               registration.TransformationEstimationPointToPlane(), criteria)
    else:
        result = registration.registration_generalized_icp(
            a, b, distance, np.eye(4), registration.TransformationEstimationForGeneralizedICP(), criteria)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "rotation_error_deg": error_of(result.transformation, truth, source, target),
            "iterations": ITERATIONS}


def run_small_gicp(source, target, truth, distance: float) -> dict:
    import small_gicp

    threads = len(os.sched_getaffinity(0))
    start = time.perf_counter()
    a, b = small_gicp.PointCloud(np.asarray(source.points)), small_gicp.PointCloud(np.asarray(target.points))
    tree = small_gicp.KdTree(b, threads)
    small_gicp.estimate_covariances(b, tree, NEIGHBOURS, threads)
    small_gicp.estimate_covariances(a, None, NEIGHBOURS, threads)
    result = small_gicp.align(b, a, tree, registration_type="GICP", max_correspondence_distance=distance,
                              num_threads=threads, max_iterations=ITERATIONS, rotation_epsilon=0.0,
                              translation_epsilon=0.0)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "rotation_error_deg": error_of(result.T_target_source, truth, source, target),
            "iterations": result.iterations}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--only", default=None, help="comma-separated problem names")
    parser.add_argument("--no-small-gicp", action="store_true")
    parser.add_argument("--json", help="write every run here")
    args = parser.parse_args(argv)

    o3d = load_open3d()
    chosen = problems(bool(os.environ.get("REGPIPE_DATA_DIR")))
    if args.only:
        chosen = [p for p in chosen if p[0] in args.only.split(",")]
    print(f"{ITERATIONS} iterations, normals/covariances from {NEIGHBOURS} neighbours inside every time; medians of "
          f"{args.repeats} alternating runs; Open3D {o3d.__version__}\n")
    print(f"{'problem':<15} {'points':>15} {'contender':<22} {'seconds':>9} {'ratio':>14} {'rot. err deg':>13}")
    runs = []
    for name, source, target, truth, distance in chosen:
        pipelines = {f"regpipe {m}": regpipe.Pipeline(index="warm-kdtree", registrar=spec(m, distance))
                     for m in ("icp-plane", "gicp")}
        contenders = {
            **{n: (lambda p=p: run_regpipe(p, source, target, truth)) for n, p in pipelines.items()},
            "open3d point-to-plane": lambda: run_open3d(o3d, "plane", source, target, truth, distance),
            "open3d gicp": lambda: run_open3d(o3d, "gicp", source, target, truth, distance),
        }
        if not args.no_small_gicp:
            contenders["small_gicp gicp"] = lambda: run_small_gicp(source, target, truth, distance)
        for run in contenders.values():  # warm-up: compile, load, first calls
            run()
        times: dict[str, list[dict]] = {n: [] for n in contenders}
        for _ in range(args.repeats):
            for n, run in contenders.items():
                times[n].append(run())
        medians = {n: float(np.median([r["seconds"] for r in rs])) for n, rs in times.items()}
        against = {"regpipe icp-plane": "open3d point-to-plane", "regpipe gicp": "open3d gicp"}
        for n, results in times.items():
            ratio = f"{medians[n] / medians[against[n]]:.2f}x Open3D" if n in against else ""
            print(f"{name:<15} {len(source):>7}/{len(target):<7} {n:<22} {medians[n]:9.3f} {ratio:>14} "
                  f"{results[-1]['rotation_error_deg']:13.2e}")
            runs.append({"problem": name, "contender": n, "median_s": medians[n], "runs": results,
                         "ratio_to_open3d": medians[n] / medians[against[n]] if n in against else None})
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(runs, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
