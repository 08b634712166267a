"""Target normals on demand against all at once, end to end, on the real pairs: what ON_DEMAND_NORMALS decides.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/normals_on_demand.py [--only CASES]
                                       [--registrars icp-plane,gicp] [--repeats 5]

For each of benchmarks/defaults_real.py's cases with a fine stage's start (``--only``: names or prefixes; the
Dragon needs REGPIPE_DATA_DIR) and each registrar, ``Pipeline(registrar=NAME).run`` with every target's normals
on demand (``regpipe.kit.surface.ON_DEMAND_NORMALS`` set to 0) and with none on demand (set past any cloud), the two
alternating in rounds in one process: the median wall times, their ratio, the share of target points ever paired,
and whether the estimates are the same (they should be, bit for bit: the same normals either way).  The built-in
threshold is the point count from which on demand pays.
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import defaults_real  # noqa: E402  the cases

import regpipe  # noqa: E402
import regpipe.kit.surface as surface  # noqa: E402

DEFAULT_CASES = "3dmatch,lpm,bunny,dragon,lidar"
EVERY, NONE = 0, 10**12  # ON_DEMAND_NORMALS: every target on demand; none


def paired_share(pipeline: regpipe.Pipeline, case) -> float:
    """The share of the target's points that some iteration paired (the normals on demand computes)."""
    seen = np.zeros(len(case.target), dtype=np.bool_)
    original = surface.Normals.cover

    def cover(self, rows):
        seen[rows[rows >= 0]] = True
        return original(self, rows)

    surface.Normals.cover = cover
    try:
        pipeline.run(case.source.points, case.target.points, initial=case.initial)
    finally:
        surface.Normals.cover = original
    return float(seen.mean())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    defaults_real.add_case_options(parser, DEFAULT_CASES)
    parser.add_argument("--registrars", default="icp-plane,gicp")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    available, names = defaults_real.asked_cases(parser, args)
    print(f"ON_DEMAND_NORMALS (built in) = {surface.ON_DEMAND_NORMALS:,}")
    print("| case | target points | registrar | paired share | all at once s | on demand s | on demand / all | same estimate |")
    print("|---|---:|---|---:|---:|---:|---:|---|")
    built_in = surface.ON_DEMAND_NORMALS
    try:
        for name, case in defaults_real.fine_starts(available, names):
            for registrar in args.registrars.split(","):
                pipeline = regpipe.Pipeline(registrar=registrar)
                pipeline.warm_up()
                surface.ON_DEMAND_NORMALS = EVERY
                share = paired_share(pipeline, case)
                seconds = {EVERY: [], NONE: []}
                estimates = {}
                for _ in range(args.repeats):  # rounds: a drifting load falls on both alike
                    for threshold in (NONE, EVERY):
                        surface.ON_DEMAND_NORMALS = threshold
                        began = time.perf_counter()
                        report = pipeline.run(case.source.points, case.target.points, initial=case.initial)
                        seconds[threshold].append(time.perf_counter() - began)
                        estimates[threshold] = report.result.transform.matrix
                at_once, on_demand = (statistics.median(seconds[t]) for t in (NONE, EVERY))
                same = bool(np.array_equal(estimates[EVERY], estimates[NONE]))
                print(f"| {name} | {len(case.target):,} | {registrar} | {share:.2f} | {at_once:.4g} | {on_demand:.4g} | "
                      f"{on_demand / at_once:.2f} | {'yes' if same else 'NO'} |", flush=True)
    finally:
        surface.ON_DEMAND_NORMALS = built_in
    return 0


if __name__ == "__main__":
    sys.exit(main())
