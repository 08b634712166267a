"""Markdown tables of a sweep of coarse + fine pipelines (docs/paper-reproduction.md, registration from unknown poses).

    python benchmarks/coarse_tables.py docs/paper/global-bunny-scans [--goal fpfh-gnc --against open3d-fpfh-ransac,kiss-matcher]

Per pipeline, pooled over the folder's problems: trials, the success rate at the sweep's thresholds (its records'
``success``), the rate at 1 degree / 1% of the diagonal (from the final errors), the rate of the coarse estimate
alone within the sweep's thresholds, and the median and 90th percentile of the coarse stage's time. Then the pairs
each pipeline failed on, and the goal check: the ``--goal`` pipeline succeeds in at least ``--rate`` of its trials,
at least as often as each ``--against`` pipeline, with a median coarse time no higher than the first of them.
"""

from __future__ import annotations

import argparse
import statistics
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from regpipe.bench import results
from regpipe.bench.config import load_config


def _within(record, rotation_deg: float, translation_rel: float, stage=None) -> bool:
    errors = stage or record
    return (record.status == "ok" and errors.rotation_error_deg is not None
            and errors.rotation_error_deg < rotation_deg and errors.translation_error_rel < translation_rel)


def _percent(count: int, total: int) -> str:
    return f"{100 * count / total:.1f}% ({count}/{total})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--goal", default="fpfh-gnc")
    parser.add_argument("--against", default="open3d-fpfh-ransac,kiss-matcher")
    parser.add_argument("--rate", type=float, default=0.95)
    args = parser.parse_args()

    config = load_config(args.folder / "config.toml")
    limits = (config.success_rotation_deg, config.success_translation_rel)
    records = [r for r in results.read(args.folder / results.RESULTS)]
    by_pipeline = defaultdict(list)
    for record in records:
        by_pipeline[record.pipeline].append(record)

    print(f"| pipeline | trials | success ({limits[0]:g} deg, {100 * limits[1]:g}%) | success (1 deg, 1%) "
          f"| coarse alone ({limits[0]:g} deg, {100 * limits[1]:g}%) | coarse s (median / p90) | total s (median) "
          "| timeouts / errors |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    summary = {}
    for pipeline, group in sorted(by_pipeline.items(), key=lambda item: -sum(r.success for r in item[1])):
        wins = sum(bool(r.success) for r in group)
        tight = sum(_within(r, 1.0, 0.01) for r in group)
        coarse = [r for r in group if r.coarse is not None]
        alone = sum(_within(r, *limits, stage=r.coarse) for r in coarse)
        coarse_s = [r.timings.coarse_s for r in group if r.status == "ok" and r.timings.coarse_s is not None]
        total_s = [r.timings.total_s for r in group if r.status == "ok"]
        median = statistics.median(coarse_s) if coarse_s else None
        summary[pipeline] = (wins / len(group), median)
        times = f"{median:.3f} / {np.percentile(coarse_s, 90):.3f}" if coarse_s else "-"
        failed = sum(r.status == "timeout" for r in group), sum(r.status == "error" for r in group)
        print(f"| {pipeline} | {len(group)} | {_percent(wins, len(group))} | {_percent(tight, len(group))} "
              f"| {_percent(alone, len(coarse)) if coarse else '-'} | {times} "
              f"| {statistics.median(total_s):.3f} | {failed[0]} / {failed[1]} |")

    print("\nFailures (fine result outside the thresholds) by pair:\n")
    for pipeline, group in sorted(by_pipeline.items()):
        misses = Counter(r.problem.split("/")[-1] for r in group if not r.success)
        if misses and len(misses) < 12:
            print(f"- {pipeline}: " + ", ".join(f"{pair} x{n}" for pair, n in misses.most_common()))
        elif misses:
            print(f"- {pipeline}: {sum(misses.values())} trials on {len(misses)} pairs")

    if args.goal in summary:
        rate, median = summary[args.goal]
        against = [name for name in args.against.split(",") if name in summary]
        checks = [(f"{args.goal} success {rate:.1%} >= {args.rate:.0%}", rate >= args.rate)]
        checks += [(f"{args.goal} {rate:.1%} >= {name} {summary[name][0]:.1%}", rate >= summary[name][0])
                   for name in against]
        if against and median is not None and summary[against[0]][1] is not None:
            reference = summary[against[0]][1]
            checks.append((f"{args.goal} median coarse {median:.3f} s <= {against[0]} {reference:.3f} s "
                           f"(ratio {median / reference:.2f})", median <= reference))
        print("\nGoal:\n")
        for words, ok in checks:
            print(f"- {'met' if ok else 'NOT met'}: {words}")


if __name__ == "__main__":
    main()
