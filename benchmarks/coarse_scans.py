"""Global registration of the Bunny's range scans from random poses: fpfh-ransac, fpfh-gnc and Open3D's RANSAC.

    python benchmarks/coarse_scans.py [--pairs 23] [--seed 0] [--no-open3d] [--json out.json]

The problems: every pair of the ten bundled scans that overlaps by at least 30%
(regpipe.datasets.bunny_scans.pairs_by_overlap, as a bench's ``pairs =
"overlap>=0.3"``: 23 of the 45 pairs), the source (the scan listed
first) turned by a uniformly random rotation about its centroid and shifted by
10% of the diagonal, seeded per pair.  Each coarse method starts from the
identity; ``icp-plane(max_correspondence_distance=0.003)`` then refines its
estimate.  Success: the refined estimate within 5 degrees and 2% of the
target's diagonal.  Coarse times are end to end (voxel downsampling, normals,
FPFH, matching, the estimate): ``register`` for regpipe, Open3D's
``voxel_down_sample`` + ``estimate_normals`` + ``compute_fpfh_feature`` +
``registration_ransac_based_on_feature_matching`` with the same voxel (1% of
the target's diagonal), radii (normals 2 voxels / 30 neighbours, FPFH 5 voxels
/ 100), inlier distance (1.5 voxels), checkers (edge length 0.9, distance) and
criteria (100,000 samples, confidence 0.999), mutual filter on, as in Open3D's
global-registration tutorial (its normals unoriented, as there).  Numba kernels
are compiled before timing.  Open3D needs libusb-1.0 loaded first (libusb-package).
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import json
import statistics
import time

import numpy as np
from scipy.spatial.transform import Rotation

from icp_dragon import load_open3d  # the same Open3D loading as the other benchmarks

import regpipe
from regpipe.datasets.bunny_scans import SCANS, pair_overlap, pairs_by_overlap

MIN_OVERLAP = 0.3
METHODS = ["fpfh-ransac", "fpfh-gnc"]
FINE = "icp-plane(max_correspondence_distance=0.003)"  # 1.5 voxels: 1 cm drifts off bun.conf on real scans


def random_motion(cloud, seed: int) -> regpipe.RigidTransform:
    rng = np.random.default_rng(seed)
    rotation = Rotation.random(random_state=rng).as_matrix()
    centre = cloud.points.mean(axis=0)
    shift = 0.1 * cloud.diagonal * rng.normal(size=3) / np.sqrt(3)
    return regpipe.RigidTransform.from_rotation_translation(rotation, centre - rotation @ centre + shift)


def open3d_ransac(o3d, source, target, voxel) -> tuple[np.ndarray, float]:
    reg = o3d.pipelines.registration
    start = time.perf_counter()
    features = []
    for cloud in (source, target):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(cloud.points)))
        down = pcd.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        features.append((down, fpfh))
    (a, fa), (b, fb) = features
    distance = 1.5 * voxel
    result = reg.registration_ransac_based_on_feature_matching(
        a, b, fa, fb, True, distance, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    return np.asarray(result.transformation), time.perf_counter() - start


def errors(estimate, truth, source, target) -> tuple[float, float]:
    error = regpipe.metrics.pose_error(estimate, truth, target.diagonal, source.points.mean(axis=0))
    return float(error.rotation_deg), float(error.translation_rel)


def refine(source, target, initial):
    built = regpipe.create("index", "kdtree").build(target.points)
    return regpipe.create("registrar", FINE).register(source, target, initial, built).transform


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=None, help="only the first N pairs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-open3d", action="store_true")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    clouds = {scan: regpipe.datasets.load(f"stanford-bunny-scans/{scan}") for scan in SCANS}
    pairs = [(a, b, pair_overlap(a, b)) for a, b in pairs_by_overlap(MIN_OVERLAP)][: args.pairs]
    o3d = None if args.no_open3d else load_open3d()
    methods = METHODS + ([] if o3d is None else ["open3d-ransac"])
    registrars = {name: regpipe.create("registrar", name) for name in METHODS}
    for registrar in registrars.values():
        registrar.warm_up()
    regpipe.create("registrar", FINE).warm_up()
    print(f"{len(pairs)} pairs with at least {MIN_OVERLAP:.0%} overlap; methods: {', '.join(methods)}")
    rows = []
    for number, (a, b, overlap) in enumerate(pairs):
        target = clouds[b]
        motion = random_motion(clouds[a], args.seed * 1000 + number)
        source = clouds[a].transformed(motion)
        truth = regpipe.datasets.relative_pose(a, b) @ motion.inverse()
        voxel = 0.01 * target.diagonal
        for method in methods:
            if method == "open3d-ransac":
                matrix, seconds = open3d_ransac(o3d, source, target, voxel)
                estimate, stop = regpipe.RigidTransform(matrix), ""
            else:
                start = time.perf_counter()
                result = registrars[method].register(source, target, regpipe.RigidTransform.identity(), None)
                seconds = time.perf_counter() - start
                estimate, stop = result.transform, result.stop_reason
            coarse_rot, coarse_tr = errors(estimate, truth, source, target)
            fine_rot, fine_tr = errors(refine(source, target, estimate), truth, source, target)
            success = fine_rot < 5.0 and fine_tr < 0.02
            rows.append(dict(source=a, target=b, overlap=overlap, method=method, coarse_s=seconds, stop_reason=stop,
                             coarse_rotation_deg=coarse_rot, coarse_translation_rel=coarse_tr,
                             fine_rotation_deg=fine_rot, fine_translation_rel=fine_tr, success=success))
            print(f"{a:>8} -> {b:<8} {overlap:4.0%} {method:<14} {seconds:6.2f} s  coarse {coarse_rot:7.2f} deg "
                  f"{100 * coarse_tr:6.2f}%  fine {fine_rot:7.3f} deg {100 * fine_tr:6.2f}%  "
                  f"{'ok' if success else 'FAIL'} {stop}", flush=True)
    print()
    print("| method | success (fine within 5 deg, 2%) | median coarse time | median coarse rotation error |")
    print("|---|---|---|---|")
    for method in methods:
        mine = [row for row in rows if row["method"] == method]
        wins = sum(row["success"] for row in mine)
        print(f"| {method} | {wins} of {len(mine)} | {statistics.median(r['coarse_s'] for r in mine):.3f} s | "
              f"{statistics.median(r['coarse_rotation_deg'] for r in mine):.2f} deg |")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=1)


if __name__ == "__main__":
    main()
