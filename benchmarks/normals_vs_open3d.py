"""regpipe's index build and surface normals beside Open3D's, for the same k.

    REGPIPE_DATA_DIR=/work/shared/data/stanford python benchmarks/normals_vs_open3d.py [--repeats 9] [--k 20]
        [--real DIR]

Clouds: the bundled Bunny (35,947 points), the 3DMatch fragment 4 (313,395; ``DIR/3dmatch-redkitchen/
cloud_bin_4.ply``, DIR defaults to $REGPIPE_REAL_DATA, else ../shared/data/real) and the Dragon (437,645; needs
REGPIPE_DATA_DIR). Timed, from a numpy array, conversions included as a user pays them:

- build: regpipe ``warm-kdtree`` ``index.build(points)``; Open3D ``KDTreeFlann(PointCloud(points))`` (what its
  registration builds).
- normals: regpipe ``regpipe.kit.surface.target_normals(cloud, index.build(points), k)`` (the k nearest, PCA,
  what icp-plane prepares; the build included); Open3D ``estimate_normals(KDTreeSearchParamKNN(k))`` on a
  ``PointCloud(points)`` (which builds its own tree) and ``np.asarray(normals)``.

Both warmed up first (one untimed call each); the libraries alternate, medians of ``--repeats``; ratio = regpipe /
Open3D (<= 1: regpipe as fast or faster). The normals are compared too: the share of points whose two normals agree
to 1 degree (up to sign).
"""

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "plugins" / "regpipe-open3d"))

import regpipe
from regpipe.kit.surface import target_normals
from regpipe_open3d._library import o3d as load_open3d


def clouds(real: Path):
    yield "bunny", regpipe.datasets.load("stanford-bunny")
    fragment = real / "3dmatch-redkitchen" / "cloud_bin_4.ply"
    if fragment.is_file():
        yield "3dmatch-frag4", regpipe.read_cloud(fragment)
    if os.environ.get("REGPIPE_DATA_DIR"):
        yield "dragon", regpipe.datasets.load("stanford-dragon")


def timed(function, repeats: int, others):
    times = []
    for _ in range(repeats):
        for other in others:  # alternate with the other library's call
            other()
        began = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - began)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--k", type=int, default=20)
    parser.add_argument("--real", type=Path,
                        default=Path(os.environ.get("REGPIPE_REAL_DATA") or ROOT.parent / "shared" / "data" / "real"))
    args = parser.parse_args()
    o3d = load_open3d()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    index = regpipe.create("index", "warm-kdtree")
    k = args.k
    print(f"{os.cpu_count()} CPUs, Open3D {o3d.__version__}, k = {k}, medians of {args.repeats} alternating runs\n")
    print("| cloud | points | what | regpipe s | Open3D s | regpipe / Open3D | normals agree (1 deg) |")
    print("|---|---:|---|---:|---:|---:|---:|")
    for name, cloud in clouds(args.real):
        points = np.array(cloud.points)  # writeable: Open3D refuses read-only arrays
        bare = regpipe.PointCloud(points)  # no normals of its own: they are estimated

        def ours_build():
            return index.build(points)

        def theirs_build():
            return o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))

        def ours_normals():
            return target_normals(bare, index.build(points), k).vectors

        def theirs_normals():
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
            return np.asarray(pcd.normals)

        for function in (ours_build, theirs_build, ours_normals, theirs_normals):
            function()
        ours_s, _ = timed(ours_build, args.repeats, [theirs_build])
        theirs_s, _ = timed(theirs_build, args.repeats, [ours_build])
        print(f"| {name} | {len(points):,} | index build | {ours_s:.4f} | {theirs_s:.4f} | {ours_s / theirs_s:.2f} | |")
        ours_s, mine = timed(ours_normals, args.repeats, [theirs_normals])
        theirs_s, theirs = timed(theirs_normals, args.repeats, [ours_normals])
        agree = np.mean(np.abs(np.einsum("ij,ij->i", mine, theirs)) >= np.cos(np.deg2rad(1.0)))
        print(f"| {name} | {len(points):,} | normals, k = {k} | {ours_s:.4f} | {theirs_s:.4f} | "
              f"{ours_s / theirs_s:.2f} | {agree:.1%} |", flush=True)


if __name__ == "__main__":
    main()
