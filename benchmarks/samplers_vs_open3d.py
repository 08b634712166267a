"""regpipe's ``voxel`` and ``random`` samplers beside Open3D's ``voxel_down_sample`` and ``random_down_sample``.

    REGPIPE_DATA_DIR=/work/shared/data/stanford python benchmarks/samplers_vs_open3d.py [--repeats 15]
        [--real DIR] [--only 3dmatch,dragon,bunny] [--json out.json]

Cases: the 3DMatch 7-scenes-redkitchen fragment 4 (313,395 points, ``DIR/3dmatch-redkitchen/cloud_bin_4.ply``;
DIR defaults to $REGPIPE_REAL_DATA, else the repository's sibling ../shared/data/real) at 5 cm and at 2 cm, the
Dragon (``stanford-dragon``, 437,645 points, needs REGPIPE_DATA_DIR) at 2 mm and the bundled Bunny (35,947
points) at 2 mm.  ``random`` keeps as many points as ``voxel`` gave on the same row (Open3D:
``random_down_sample(that / N)``).

Timed: regpipe ``sampler.sample(cloud, rng)`` on a PointCloud, against Open3D from a numpy array,
``o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(size)`` (resp.
``random_down_sample(ratio)``) and ``np.asarray(result.points)`` (the conversions in and out included, as a
regpipe user pays them).  Warm: each sampler's ``warm_up`` (numba compiled or loaded) and one untimed call of
everything first; then the two libraries alternate, which goes first alternating too, and each time is the median
of ``--repeats`` (at least 9) runs.  ratio = regpipe / Open3D of the medians (<= 1: regpipe as fast or faster);
best / best = the same of the fastest runs, Open3D's time in its best conditions.  Every cloud is read before
anything is timed: Open3D's 5 cm time on the fragment fell from 21 to 11 ms once the Dragon had been read in
the same process (likely glibc's malloc, whose threshold for mapping fresh pages rises after a large block is
freed), so both are timed in that state, as in a process that has loaded data.  The load
average (os.getloadavg) is printed before and after: on a shared machine the times move with it, the ratio less.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from functools import partial
from pathlib import Path

import numpy as np
import open3d as o3d

import regpipe
from regpipe.kit.warmup import warm_up

ROOT = Path(__file__).resolve().parent.parent
FRAGMENT = "3dmatch-redkitchen/cloud_bin_4.ply"


def cases(real: Path, only: list[str] | None):
    wanted = lambda name: not only or any(name.startswith(o) for o in only)
    if wanted("3dmatch"):
        fragment = regpipe.io.read_cloud(real / FRAGMENT)
        yield "3dmatch-frag4", fragment, 0.05
        yield "3dmatch-frag4", fragment, 0.02
    if wanted("dragon"):
        if os.environ.get("REGPIPE_DATA_DIR"):
            yield "dragon", regpipe.datasets.load("stanford-dragon"), 0.002
        else:
            print("dragon: skipped (set REGPIPE_DATA_DIR to the Stanford folder)")
    if wanted("bunny"):
        yield "bunny", regpipe.datasets.load("stanford-bunny"), 0.002


def alternate(ours, theirs, repeats: int) -> dict[str, list[float]]:
    """The seconds of each run of ``ours`` and of ``theirs``, run alternately (the first of each pair alternating)."""
    times: dict[str, list[float]] = {"ours": [], "theirs": []}
    for r in range(repeats):
        pair = [("ours", ours), ("theirs", theirs)]
        for name, call in pair if r % 2 == 0 else pair[::-1]:
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="runs of each, alternating (at least 9)")
    parser.add_argument("--real", type=Path, default=Path(os.environ.get("REGPIPE_REAL_DATA",
                                                                           ROOT.parent / "shared/data/real")))
    parser.add_argument("--only", help="comma list of case prefixes: 3dmatch, dragon, bunny")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    repeats = max(9, args.repeats)
    load_before = os.getloadavg()
    print(f"load average (1, 5, 15 min) before: {load_before[0]:.2f} {load_before[1]:.2f} {load_before[2]:.2f}; "
          f"{os.cpu_count()} CPUs; median of {repeats} alternating runs each")
    rows = []
    # Every cloud read before anything is timed (see the docstring: glibc's malloc state).
    for name, cloud, size in list(cases(args.real, args.only.split(",") if args.only else None)):
        points = np.array(cloud.points)  # writable: Open3D's Vector3dVector wants one
        voxel = regpipe.create("sampler", f"voxel(size={size!r})")
        warm_up(voxel)
        kept = len(voxel.sample(cloud, None))
        random = regpipe.create("sampler", f"random(n={kept})")
        warm_up(random)
        ratio = kept / len(cloud)
        rng = np.random.default_rng(0)

        def open3d_voxel(points=points, size=size):
            return np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(size).points)

        def open3d_random(points=points, ratio=ratio):
            return np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).random_down_sample(ratio).points)

        assert len(open3d_voxel()) == kept  # the same grid: the same voxels
        for sampler, ours, theirs, what in (
                ("voxel", partial(voxel.sample, cloud, rng), open3d_voxel, "voxel_down_sample"),
                ("random", partial(random.sample, cloud, rng), open3d_random, "random_down_sample")):
            ours(), theirs()  # untimed: first-touch costs
            times = alternate(ours, theirs, repeats)
            regpipe_s, open3d_s = statistics.median(times["ours"]), statistics.median(times["theirs"])
            rows.append({"case": name, "points": len(cloud), "size": size, "out": kept, "sampler": sampler,
                         "open3d": what, "regpipe_s": regpipe_s, "open3d_s": open3d_s,
                         "ratio": regpipe_s / open3d_s, "best_ratio": min(times["ours"]) / min(times["theirs"])})
    load_after = os.getloadavg()
    print()
    print("| case | points | edge | out | regpipe | Open3D | regpipe s | Open3D s | regpipe / Open3D | best / best |")
    print("|---|---:|---:|---:|---|---|---:|---:|---:|---:|")
    for row in rows:
        print(f"| {row['case']} | {row['points']:,} | {row['size'] * 100:g} cm | {row['out']:,} | `{row['sampler']}` | "
              f"`{row['open3d']}` | {row['regpipe_s']:.4f} | {row['open3d_s']:.4f} | {row['ratio']:.2f} | "
              f"{row['best_ratio']:.2f} |")
    print()
    print(f"load average (1, 5, 15 min) after: {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "load_before": load_before, "load_after": load_after,
                                         "repeats": repeats}, indent=1))


if __name__ == "__main__":
    main()
