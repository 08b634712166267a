"""Build and query times of the built-in neighbour indexes, their exactness, and brute-force throughput.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/indexes.py [--quick] [--json out.json]

Clouds: the bundled Bunny and, from REGPIPE_DATA_DIR, the Armadillo stand-in (the
remesh sampled by area to the real Armadillo's 172,974 points) and the Dragon
(437,645 points); plus random subsets of the largest
cloud at growing sizes, from which the growth exponent of time against n is fitted.
Each cloud is queried by a copy of itself moved by 15 degrees / 2% of its diagonal
(a first ICP iteration: no hints), then by that copy moved a little further, with
the first answers as hints (a late ICP iteration).  Exactness is the share of
queries whose distance equals scipy cKDTree's (relative 1e-12).  Numba kernels
are compiled before anything is timed.  Everything is seeded.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numba
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import regpipe

INDEXES = ["kdtree", "warm-kdtree", "delaunay", "brute"]
# Textbook costs for n targets and m queries (the comparison of the seed paper's Table 1).
COMPLEXITY = {
    "kdtree": ("O(n log n)", "O(m log n) typical"),
    "warm-kdtree": ("O(n log n)", "O(m log n) cold; near O(m) with close hints"),
    "delaunay": ("O(n log n) expected (Qhull)", "O(m n^(1/3)) cold walks; O(m) with close hints"),
    "brute": ("O(n)", "O(m n)"),
}


def motion(angle_deg: float, fraction: float, diagonal: float, seed: int) -> Rotation:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    return Rotation.from_rotvec(np.deg2rad(angle_deg) * axis / np.linalg.norm(axis)), (
        fraction * diagonal * direction / np.linalg.norm(direction)
    )


def moved(points: np.ndarray, angle_deg: float, fraction: float, seed: int) -> np.ndarray:
    diagonal = float(np.linalg.norm(points.max(0) - points.min(0)))
    rotation, shift = motion(angle_deg, fraction, diagonal, seed)
    centre = points.mean(axis=0)
    return rotation.apply(points - centre) + centre + shift


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - start, out


def warm_up() -> None:
    """Compile every numba kernel once on a tiny cloud, so no timing includes compilation."""
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 3))
    for spec in INDEXES:
        index = regpipe.create("index", spec).build(points)
        _, i = index.query(points[:50])
        index.query(points[:50], hint=i)


def measure_cloud(name: str, points: np.ndarray, specs: list[str], brute_budget_s: float) -> list[dict]:
    cold_queries = moved(points, 15.0, 0.02, seed=1)
    warm_queries = moved(cold_queries, 0.2, 0.0005, seed=2)
    reference_tree = cKDTree(points)
    reference = {"cold": reference_tree.query(cold_queries, workers=-1)[0]}
    reference["warm"] = reference_tree.query(warm_queries, workers=-1)[0]
    rows = []
    for spec in specs:
        row = {"cloud": name, "n": len(points), "index": spec}
        queries_cold, queries_warm = cold_queries, warm_queries
        if spec == "brute":
            # brute force on big clouds: time as many queries as the budget allows (measured, not estimated)
            probe = max(64, min(len(points), int(2e8 / len(points))))
            t_probe, _ = timed(regpipe.create("index", spec).build(points).query, cold_queries[:probe])
            fits = int(min(len(points), max(probe, probe * brute_budget_s / max(t_probe, 1e-9) / 2)))
            queries_cold, queries_warm = cold_queries[:fits], warm_queries[:fits]
            row["queries_timed"] = fits
        row["build_s"], index = timed(regpipe.create("index", spec).build, points)
        row["cold_query_s"], (d_cold, i_cold) = timed(index.query, queries_cold)
        row["warm_query_s"], (d_warm, _) = timed(index.query, queries_warm, hint=i_cold)
        scale = len(points) / len(queries_cold)  # per full pass, when brute timed a subset
        row["cold_query_s_full"] = row["cold_query_s"] * scale
        row["warm_query_s_full"] = row["warm_query_s"] * scale
        row["exact"] = float(
            np.mean(np.isclose(d_cold, reference["cold"][: len(d_cold)], rtol=1e-12, atol=0))
            * 0.5
            + np.mean(np.isclose(d_warm, reference["warm"][: len(d_warm)], rtol=1e-12, atol=0)) * 0.5
        )
        rows.append(row)
        print(
            f"  {name:<12} n={len(points):>7} {spec:<12} build {row['build_s']:8.3f} s"
            f"  cold {row['cold_query_s_full']:8.3f} s  warm {row['warm_query_s_full']:8.3f} s"
            f"  exact {100 * row['exact']:6.2f}%" + (f"  (timed {len(queries_cold)} queries)" if spec == "brute" else ""),
            flush=True,
        )
    return rows


def brute_throughput(n: int, m: int, threads: int | None) -> float:
    """Gpairs/s of the brute kernel: m queries x n targets, on the given number of threads."""
    rng = np.random.default_rng(3)
    targets = rng.uniform(-1, 1, size=(n, 3))
    queries = rng.uniform(-1, 1, size=(m, 3))
    index = regpipe.create("index", "brute").build(targets)
    previous = numba.get_num_threads()
    numba.set_num_threads(threads or previous)
    try:
        index.query(queries[:256])
        best = min(timed(index.query, queries)[0] for _ in range(3))
    finally:
        numba.set_num_threads(previous)
    return n * m / best / 1e9


def growth(rows: list[dict], key: str) -> dict:
    """Least-squares slope of log(time) against log(n), per index."""
    slopes = {}
    for spec in {r["index"] for r in rows}:
        mine = [r for r in rows if r["index"] == spec and r[key] > 0]
        if len(mine) >= 2:
            n = np.log([r["n"] for r in mine])
            t = np.log([r[key] for r in mine])
            slopes[spec] = float(np.polyfit(n, t, 1)[0])
    return slopes


def armadillo_standin() -> np.ndarray:
    """The Armadillo remesh, sampled uniformly by area to the full Armadillo's 172,974 points (seed 0)."""
    mesh = regpipe.datasets.load("stanford-armadillo-remesh")
    sampler = regpipe.create("sampler", "surface(n=172974, seed=0)")
    return sampler.sample(mesh, np.random.default_rng(0)).points


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small clouds only: a smoke run of a minute or two")
    parser.add_argument("--brute-budget", type=float, default=60.0, help="seconds for brute-force queries per cloud")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)

    warm_up()
    clouds = {"bunny": regpipe.datasets.load("stanford-bunny").points}
    if os.environ.get("REGPIPE_DATA_DIR") and not args.quick:
        clouds["armadillo-standin"] = armadillo_standin()
        clouds["dragon"] = regpipe.datasets.load("stanford-dragon").points
    else:
        print("(Bunny only: set REGPIPE_DATA_DIR and drop --quick for the Armadillo stand-in and the Dragon)",
              file=sys.stderr)
    print(f"numba threads: {numba.get_num_threads()}, threading layer after warm-up: {numba.threading_layer()}")

    print("Clouds:")
    rows = []
    for name, points in clouds.items():
        rows += measure_cloud(name, points, INDEXES, args.brute_budget)

    largest_name, largest = max(clouds.items(), key=lambda item: len(item[1]))
    sizes = [s for s in (5_000, 20_000, 80_000, 200_000, len(largest)) if s <= len(largest)]
    if args.quick:
        sizes = sizes[:3]
    print(f"Random subsets of {largest_name} (for the growth exponents):")
    scaling = []
    rng = np.random.default_rng(4)
    for size in sizes:
        subset = largest[np.sort(rng.choice(len(largest), size, replace=False))]
        scaling += measure_cloud(f"{largest_name}/{size}", subset, INDEXES, args.brute_budget / 2)

    print("\nGrowth exponent of time against n (time ~ n^k; queries: m = n, so brute's pass is ~n^2):")
    exponents = {key: growth(scaling, key) for key in ("build_s", "cold_query_s_full", "warm_query_s_full")}
    print(f"  {'index':<12} {'build':>6} {'cold':>6} {'warm':>6}   textbook build | query")
    for spec in INDEXES:
        values = [exponents[k].get(spec, float("nan")) for k in exponents]
        build, query = COMPLEXITY[spec]
        print(f"  {spec:<12} {values[0]:6.2f} {values[1]:6.2f} {values[2]:6.2f}   {build} | {query}")

    n, m = (50_000, 10_000) if args.quick else (437_645, 20_000)
    threads = numba.get_num_threads()
    rates = {"all": brute_throughput(n, m, None), "1": brute_throughput(n, m, 1)}
    print(f"\nBrute-force kernel, {m} queries x {n} targets: {rates['all']:.2f} Gpairs/s on {threads} threads, "
          f"{rates['1']:.2f} Gpairs/s on 1 (a full {n}-point pass, n^2 pairs: {n * n / rates['all'] / 1e9:.1f} s)")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"clouds": rows, "scaling": scaling, "exponents": exponents, "brute_gpairs_s": rates,
                       "threads": threads}, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
