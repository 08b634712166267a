"""Markdown tables of bench result folders, for docs/paper-reproduction.md.

    python benchmarks/paper_tables.py results/exp1-bunny [results/exp45-bunny-scans ...]

Reads each DIR/results.jsonl (through regpipe's own summary) and prints one table per folder.
"""

import sys
from pathlib import Path

from regpipe.bench import results
from regpipe.bench.summary import summarise


def fmt(value, digits=2):
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def main(folders):
    for folder in map(Path, folders):
        rows = summarise(results.read(folder / results.RESULTS))
        print(f"\n**{folder.name}** (`{folder}/results.jsonl`)\n")
        print("| problem | pipeline | trials | success | rot err deg (median / p90) | trans err rel (median) "
              "| iterations | time to accuracy s | sample s | index s | register s | total s |")
        print("|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['problem']} | {r['pipeline']} | {r['trials']} | {r['success_rate']:.0%} "
                  f"| {fmt(r['rotation_error_deg_median'])} / {fmt(r['rotation_error_deg_p90'])} "
                  f"| {fmt(r['translation_error_rel_median'])} | {fmt(r['iterations_median'])} "
                  f"| {fmt(r['time_to_accuracy_s_median'])} | {fmt(r['sample_s_median'])} "
                  f"| {fmt(r['index_build_s_median'])} | {fmt(r['register_s_median'])} | {fmt(r['total_s_median'])} |"
                  + (f" {r['timeouts']} timeouts" if r["timeouts"] else "") + (f" {r['errors']} errors" if r["errors"] else ""))


if __name__ == "__main__":
    main(sys.argv[1:])
