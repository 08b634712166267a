"""What a registrar parameter of the ICP loop costs in accuracy and saves in iterations and time, on real pairs.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/stopping.py [--only CASES] [--registrars icp-plane,gicp,icp]
                                     [--parameter min_motion_bound] [--values 0,0.001,0.003,0.01] [--repeats 3]
    ... benchmarks/stopping.py --parameter wide_points --values 0,8192

For each of benchmarks/defaults_real.py's cases with a fine stage's start (the identity or regpipe's coarse
estimate, as there; not 3dmatch-random; the Dragon needs REGPIPE_DATA_DIR) and each registrar, ``Pipeline(registrar=f"{name}({parameter}={value})")`` for
each value: iterations, stop reason, the rotation and translation errors against the case's reference, and the
wall time of ``Pipeline.run`` (median of ``--repeats``, the values alternating in rounds).  The first value is
the baseline each row's changes are measured against (``min_motion_bound``: stopping on a small motion;
``wide_points``: pairing a subset while the bound is wide).
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import defaults_real  # noqa: E402  the cases and their references

import regpipe  # noqa: E402

DEFAULT_CASES = "pcl-bunny,lpm,bunny,lidar,3dmatch"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    defaults_real.add_case_options(parser, DEFAULT_CASES)
    parser.add_argument("--registrars", default="icp-plane,gicp,icp")
    parser.add_argument("--parameter", default="min_motion_bound")
    parser.add_argument("--values", default="0,0.001,0.003,0.01")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    available, names = defaults_real.asked_cases(parser, args)
    fractions = [float(f) if "." in f or "e" in f else int(f) for f in args.values.split(",")]
    print(f"| case | registrar | {args.parameter} | iterations | stop | rot (deg) | trans (m) | s | vs first: iterations, "
          "rot, s |")
    print("|---|---|---:|---:|---|---:|---:|---:|---|")
    summary: dict = {}  # (registrar, value) -> [(iterations saved, |rotation change|, time ratio)]
    for name, case in defaults_real.fine_starts(available, names):
        for registrar in args.registrars.split(","):
            pipelines = [regpipe.Pipeline(registrar=f"{registrar}({args.parameter}={f!r})") for f in fractions]
            for pipeline in pipelines:
                pipeline.warm_up()
            seconds = [[] for _ in fractions]
            reports = [None] * len(fractions)
            for _ in range(args.repeats):  # rounds: drifting load falls on every fraction alike
                for i, pipeline in enumerate(pipelines):
                    began = time.perf_counter()
                    reports[i] = pipeline.run(case.source.points, case.target.points, initial=case.initial)
                    seconds[i].append(time.perf_counter() - began)
            base = None
            for f, report, times in zip(fractions, reports, seconds):
                rot, trans = defaults_real.errors(report.result.transform, case)
                row = (report.result.iterations, rot, statistics.median(times))
                base = base or row
                change = (f"{row[0] - base[0]:+d}, {rot - base[1]:+.4f} deg, {row[2] / base[2]:.2f}x"
                          if row is not base else "-")
                if row is not base:
                    summary.setdefault((registrar, f), []).append((1 - row[0] / max(base[0], 1), abs(rot - base[1]),
                                                                   row[2] / base[2]))
                print(f"| {case.name} | {registrar} | {f:g} | {row[0]} | {report.result.stop_reason} | {rot:.4f} | "
                      f"{trans:.5f} | {row[2]:.4g} | {change} |", flush=True)
    print(f"\nAgainst {args.parameter}={fractions[0]:g}:")
    for (registrar, f), changes in summary.items():
        print(f"- {registrar}, {f:g}: median {100 * statistics.median(c[0] for c in changes):.0f}% fewer iterations, "
              f"time x{statistics.median(c[2] for c in changes):.2f} (median; {min(c[2] for c in changes):.2f}-"
              f"{max(c[2] for c in changes):.2f}), largest rotation change {max(c[1] for c in changes):.4f} deg over "
              f"{len(changes)} cases")
    return 0


if __name__ == "__main__":
    sys.exit(main())
