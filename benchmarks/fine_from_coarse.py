"""Refine a sweep's recorded coarse estimates again with a fine registrar: fine-stage time, iterations and errors.

    python benchmarks/fine_from_coarse.py docs/paper/global-bunny-scans [--pipeline fpfh-gnc] [--trials 2]
        [--registrar "icp-plane(max_correspondence_distance=0.003, max_iterations=100)"] [--from-truth]

Each problem is made again from the folder's config.toml and the record's problem seed; the registrar starts from
the record's coarse transform (``--from-truth``: from the ground truth itself, to see where the fine registrar
drifts to from the right answer), on a kdtree index, after a warm-up. To compare two versions of regpipe, run it in
each checkout in turn (alternating, on the same machine state) and compare the printed times as a ratio.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import regpipe
from regpipe.bench import results
from regpipe.bench.config import load_config
from regpipe.bench.problems import make_problem


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--pipeline", default="fpfh-gnc")
    parser.add_argument("--trials", type=int, default=2, help="the first N trials of each problem")
    parser.add_argument("--registrar", default="icp-plane(max_correspondence_distance=0.003, max_iterations=100)")
    parser.add_argument("--from-truth", action="store_true", help="start from the ground truth, not the coarse estimate")
    args = parser.parse_args()

    config = load_config(args.folder / "config.toml")
    records = [r for r in results.read(args.folder / results.RESULTS)
               if r.pipeline == args.pipeline and r.trial < args.trials and r.coarse is not None]
    registrar = regpipe.create("registrar", args.registrar)
    registrar.warm_up()
    seconds, iterations, errors, reasons = 0.0, 0, [], {}
    for record in records:
        problem = make_problem(config.problem_spec(record.problem), np.random.default_rng(record.problem_seed))
        built = regpipe.create("index", "kdtree").build(problem.target.points)
        start = time.perf_counter()
        initial = problem.truth if args.from_truth else regpipe.RigidTransform(np.array(record.coarse.transform))
        result = registrar.register(problem.source, problem.target, initial, built)
        seconds += time.perf_counter() - start
        iterations += result.iterations
        reasons[result.stop_reason] = reasons.get(result.stop_reason, 0) + 1
        error = regpipe.metrics.pose_error(result.transform, problem.truth, problem.target.diagonal,
                                           problem.source.points.mean(axis=0))
        errors.append(error.rotation_deg)
    worst = sorted(zip(errors, (r.problem for r in records)), reverse=True)[:3]
    print(f"regpipe at {Path(regpipe.__file__).parent.parent}: {len(records)} trials, fine stage {seconds:.2f} s, "
          f"{iterations} iterations, stops {reasons}, rotation error median {np.median(errors):.4f} deg, "
          f"worst {', '.join(f'{e:.2f} ({p})' for e, p in worst)}")


if __name__ == "__main__":
    main()
