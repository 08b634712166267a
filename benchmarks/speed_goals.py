"""Every speed figure regpipe holds itself to, in one run, each against its goal.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/speed_goals.py [--repeats 5] [--only CASES] [--json OUT]
                                                                        [--skip-first-run]

Two measurements, each a script of its own that can also be run alone:

- End to end on real data (benchmarks/defaults_real.py ``--separate``): 3DMatch, PCL's and libpointmatcher's scans,
  three Bunny scan pairs, the Dragon and a synthetic LiDAR pair raw and voxelised; regpipe's default pipeline
  ``Pipeline()`` against Open3D's point-to-plane with its documented defaults (every point), and regpipe's
  ``Pipeline(sampler="voxel(size=V)")`` against Open3D's point-to-plane tuned by hand on the same voxel (small_gicp
  beside them in the rows); all in one process, the contenders alternating in rounds, then each library in a
  process of its own.  Wall seconds from the numpy points to the estimate, medians of ``--repeats``.
- A new user's first run (benchmarks/first_run.py): each built-in's warm-up on an empty numba cache and on a filled
  one, the README's first ``regpipe run``, ``import regpipe``, ``regpipe --help`` and ``regpipe plugins``.

Then one table of regpipe's speed goals: regpipe / Open3D <= 0.5 on every case, in one process and in separate
processes; the first run <= 10 s; every warm-up <= 15 s; ``import regpipe`` and ``regpipe --help`` <= 0.3 s;
``regpipe plugins`` <= 1.5 s.  "met" or "missed" per row, and the figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: regpipe contender -> the Open3D contender it is held against, like for like (the same points, the same voxel).
PAIRINGS = {
    "regpipe Pipeline() [icp-plane]": "Open3D p2l default",
    "regpipe Pipeline(sampler=voxel) [tuned voxel]": "Open3D p2l tuned",
}
RATIO_GOAL = 0.5
#: first_run.py row kind -> the most seconds, cold (an empty compile cache)
FIRST_RUN_GOALS = {"first run": 10.0, "warm-up": 15.0, "import": 0.3, "help": 0.3, "plugins": 1.5}


def ratios(rows: list) -> dict:
    """(case, regpipe contender) -> regpipe seconds / Open3D seconds, where both ran."""
    seconds = {(r["case"], r["contender"]): r["seconds"] for r in rows}
    out = {}
    for (case, contender), mine in seconds.items():
        theirs = seconds.get((case, PAIRINGS.get(contender)))
        if contender in PAIRINGS and mine and theirs:
            out[case, contender] = (mine / theirs, mine, theirs)
    return out


def goal_table(together: list, apart: list, first_run: list | None) -> tuple[str, int, int]:
    lines = ["| goal | case or command | figure | met? |", "|---|---|---:|---|"]
    met = total = 0
    one, separate = ratios(together), ratios(apart)
    for key in one:
        for way, table in (("one process", one), ("separate processes", separate)):
            if key not in table:
                continue
            ratio, mine, theirs = table[key]
            ok = ratio <= RATIO_GOAL
            met, total = met + ok, total + 1
            lines.append(f"| {key[1]} / {PAIRINGS[key[1]]} <= {RATIO_GOAL}, {way} | {key[0]} | {ratio:.2f} "
                         f"({mine:.4g} s / {theirs:.4g} s) | {'met' if ok else 'missed'} |")
    for row in first_run or []:
        limit = FIRST_RUN_GOALS.get(row["kind"])
        if limit is None:
            continue
        ok = row["cold_s"] <= limit
        met, total = met + ok, total + 1
        lines.append(f"| cold <= {limit:g} s | {row['what']} | {row['cold_s']:.2f} s (warm {row['warm_s']:.2f} s) | "
                     f"{'met' if ok else 'missed'} |")
    return "\n".join(lines), met, total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--only", help="defaults_real.py's cases (a comma list of names or prefixes)")
    parser.add_argument("--skip-first-run", action="store_true", help="only the end-to-end times")
    parser.add_argument("--json", type=Path, help="write both scripts' rows and the goals here")
    args = parser.parse_args()
    began = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        together_json = Path(folder) / "together.json"
        command = [sys.executable, str(HERE / "defaults_real.py"), "--repeats", str(args.repeats), "--separate",
                   "--json", str(together_json)] + (["--only", args.only] if args.only else [])
        print("$ " + " ".join(command[1:]), flush=True)
        subprocess.run(command, check=True)  # its tables as it goes: several minutes
        together = json.loads(together_json.read_text())["rows"]
        apart = json.loads(together_json.read_text()).get("separate_rows", [])
        first_run = None
        if not args.skip_first_run:
            first_json = Path(folder) / "first.json"
            command = [sys.executable, str(HERE / "first_run.py"), "--json", str(first_json)]
            print("$ " + " ".join(command[1:]), flush=True)
            subprocess.run(command, check=True)
            first_run = json.loads(first_json.read_text())["rows"]
    table, met, total = goal_table(together, apart, first_run)
    print("Goals\n")
    print(table)
    print(f"\n{met} of {total} goals met; {time.perf_counter() - began:.0f} s in all")
    if args.json:
        args.json.write_text(json.dumps({"together": together, "separate": apart, "first_run": first_run,
                                         "met": met, "total": total}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
