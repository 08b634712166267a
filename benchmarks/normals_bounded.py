"""icp-plane's target normals three ways that give the same neighbourhoods: warm-kdtree's one search
(``query_neighbourhoods``: the nearest k within the radius, never fewer than the nearest few), a search bounded by
the radius then a second one for the points it leaves short (any index's ``query_knn``), and the unbounded nearest
k filtered by the radius.

    python benchmarks/normals_bounded.py [--repeats 7] [--data DIR]

Clouds: PCL's bun4.pcd (361 points; DIR as in benchmarks/defaults_real.py), the Bunny scan bun000 (40,256),
benchmarks/lidar_rings.py's target scan raw (26,515) and voxelised (9,580).  Radius 2.5 point spacings, 20
neighbours, at least 10 (icp-plane's defaults), on a warm-kdtree.  The ways alternate; medians of ``--repeats``;
the normals are checked to agree (which points have one, and their directions to 1e-9).
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import defaults_real  # noqa: E402
import lidar_rings  # noqa: E402

import regpipe  # noqa: E402
from regpipe.kit.normals import pca_normals  # noqa: E402
from regpipe.kit.surface import target_normals  # noqa: E402


def filtered(cloud, index, k, radius, least):
    """The definition: the unbounded nearest k, those past the radius dropped but for the nearest ``least``."""
    distances, rows = index.query_knn(cloud.points, k)
    far = distances > radius
    far[:, :least] = False
    return pca_normals(cloud.points, np.where(far, -1, rows))


class KnnOnly:
    """An index's query_knn alone: target_normals then takes its two searches."""

    def __init__(self, index):
        self.query_knn = index.query_knn


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--data", type=Path, default=defaults_real.default_data())
    args = parser.parse_args()
    _, lidar, _ = lidar_rings.pair()
    clouds = {"pcl bun4": regpipe.read_cloud(args.data / "pcl-bunny" / "bun4.pcd"),
              "bunny bun000": regpipe.datasets.load("stanford-bunny-scans/bun000"),
              "lidar raw": lidar, "lidar voxelised": lidar_rings.voxelised(lidar, lidar)[1]}
    print("| cloud | points | one search ms | two searches ms | filtered ms | one / two | one / filtered | same normals |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, cloud in clouds.items():
        index = regpipe.create("index", "warm-kdtree").build(cloud.points)
        distances, _ = index.query_knn(cloud.points, 2)
        radius = 2.5 * float(np.median(distances[:, 1]))
        ways = {"one": lambda: target_normals(cloud, index, 20, radius, 10),
                "two": lambda: target_normals(cloud, KnnOnly(index), 20, radius, 10),
                "filtered": lambda: filtered(cloud, index, 20, radius, 10)}
        seconds = {way: [] for way in ways}
        for _ in range(args.repeats + 1):  # the first round warms up, untimed
            for way, run in ways.items():
                began = time.perf_counter()
                run()
                seconds[way].append(time.perf_counter() - began)
        one, two, (vectors, valid) = (ways[w]() for w in ways)
        same = all(np.array_equal(n.valid, valid)
                   and np.allclose(np.abs(np.einsum("ij,ij->i", n.vectors[valid], vectors[valid])), 1, atol=1e-9)
                   for n in (one, two))
        o, t, f = (statistics.median(seconds[w][1:]) * 1e3 for w in ways)
        print(f"| {name} | {len(cloud):,} | {o:.3g} | {t:.3g} | {f:.3g} | {o / t:.2f} | {o / f:.2f} | "
              f"{'yes' if same else 'NO'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
