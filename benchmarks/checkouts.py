"""One change's effect end to end: regpipe pipelines on the real pairs, timed in two (or more) checkouts in turn.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/checkouts.py --root BEFORE --root . [--only CASES]
                                       [--registrars icp-plane,gicp] [--repeats 5] [--rounds 2]

``git worktree add /tmp/before REV`` (and ``pip install --no-deps -e /tmp/before`` or ``python setup.py build_ext
--inplace`` there, for its compiled kernels) gives BEFORE.  For each of benchmarks/defaults_real.py's cases with a
fine stage's start (``--only``: names or prefixes) and each registrar, every checkout runs
``Pipeline(registrar=NAME).run`` ``--repeats`` times in a process of its own (its regpipe first on the path), the
checkouts in turn, ``--rounds`` times, so a drifting load falls on each alike.  Printed: each checkout's median wall
time over all its rounds, the ratio of each to the first, and whether the estimates, iterations and stop reasons
agree (a change meant to be exact should say "same").
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def measure(args) -> None:
    """In a child: this checkout's times and results, one JSON line per (case, registrar)."""
    from regpipe import runtime

    runtime.configure()
    import defaults_real

    import regpipe

    available, names = defaults_real.asked_cases(argparse.ArgumentParser(), args)
    for name, case in defaults_real.fine_starts(available, names):
        for registrar in args.registrars.split(","):
            pipeline = regpipe.Pipeline(registrar=registrar)
            pipeline.warm_up()
            pipeline.run(case.source.points, case.target.points, initial=case.initial)  # first calls, untimed
            seconds = []
            for _ in range(args.repeats):
                began = time.perf_counter()
                report = pipeline.run(case.source.points, case.target.points, initial=case.initial)
                seconds.append(time.perf_counter() - began)
            rotation, _ = defaults_real.errors(report.result.transform, case)
            print(json.dumps({"case": name, "registrar": registrar, "seconds": seconds,
                              "iterations": report.result.iterations, "stop": report.result.stop_reason,
                              "rotation_deg": rotation, "matrix": report.result.transform.matrix.tolist()}),
                  flush=True)


def main() -> int:
    import defaults_real

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", action="append", type=Path, help="a regpipe checkout (repeatable; the first is "
                                                                   "the baseline)")
    defaults_real.add_case_options(parser, "3dmatch,pcl,lpm,bunny,dragon,lidar")
    parser.add_argument("--registrars", default="icp-plane,gicp")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--here", action="store_true", help=argparse.SUPPRESS)  # a child: measure this process
    args = parser.parse_args()
    if args.here:
        measure(args)
        return 0
    if not args.root or len(args.root) < 2:
        parser.error("give two checkouts or more: --root BEFORE --root AFTER")
    if len({r.resolve() for r in args.root}) < len(args.root):
        parser.error("each --root once: the same checkout twice would be timed as one")
    runs: dict = {}  # (root, case, registrar) -> [rows]
    for _ in range(args.rounds):
        for root in args.root:
            env = {**os.environ, "PYTHONPATH": str(root.resolve())}
            command = [sys.executable, __file__, "--here", "--only", args.only or "", "--data", str(args.data),
                       "--registrars", args.registrars, "--repeats", str(args.repeats)]
            out = subprocess.run(command, env=env, cwd=root, check=True, capture_output=True, text=True).stdout
            for line in out.splitlines():
                if line.startswith("{"):
                    row = json.loads(line)
                    runs.setdefault((str(root), row["case"], row["registrar"]), []).append(row)
    base = str(args.root[0])
    print("| case | registrar | " + " | ".join(f"{r} s" for r in args.root) + " | ratios to the first | results |")
    print("|---|---|" + "---:|" * len(args.root) + "---|---|")
    for (root, case, registrar), rows in runs.items():
        if root != base:
            continue
        medians, same = [], True
        for other in args.root:
            theirs = runs[(str(other), case, registrar)]
            medians.append(statistics.median(s for r in theirs for s in r["seconds"]))
            last, first = theirs[-1], rows[-1]
            same &= (last["matrix"] == first["matrix"] and last["iterations"] == first["iterations"]
                     and last["stop"] == first["stop"])
        detail = "same" if same else "differ: " + ", ".join(
            f"{runs[(str(o), case, registrar)][-1]['iterations']} it, {runs[(str(o), case, registrar)][-1]['stop']}, "
            f"{runs[(str(o), case, registrar)][-1]['rotation_deg']:.4f} deg" for o in args.root)
        ratios = ", ".join(f"{m / medians[0]:.2f}" for m in medians[1:])
        print(f"| {case} | {registrar} | " + " | ".join(f"{m:.4g}" for m in medians) + f" | {ratios} | {detail} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
