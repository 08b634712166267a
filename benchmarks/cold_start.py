"""First run against second: does compiling stay out of the timed stages?

    python benchmarks/cold_start.py [--config benchmarks/cold_start.toml] [--workers 2] [--keep DIR]

Runs ``regpipe bench CONFIG`` twice in fresh processes sharing one numba cache
folder that starts empty (``NUMBA_CACHE_DIR``), as a new user's first and
second runs are, and compares every task's stage times (sample, index build,
register) and the start of its history (iteration 0's elapsed time) between
the two.  A stage passes when first <= 1.3 x second + 0.2 s.  Also prints each
run's wall time and its warm-up (compile) seconds from ``runs.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ("sample_s", "index_build_s", "register_s")
HERE = Path(__file__).resolve().parent


def bench(config: Path, out: Path, workers: int, cache: Path) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "regpipe", "bench", str(config), "--out", str(out), "--workers",
                    str(workers), "--no-progress"], env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def records(out: Path) -> dict[tuple, dict]:
    lines = (out / "results.jsonl").read_text().splitlines()
    return {(r["problem"], r["pipeline"], r["trial"]): r for r in map(json.loads, lines)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=HERE / "cold_start.toml")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", type=Path, help="keep both result folders here")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as scratch:
        root = args.keep or Path(scratch)
        cache = Path(scratch) / "numba-cache"
        cache.mkdir()
        walls = [bench(args.config, root / name, args.workers, cache) for name in ("first", "second")]
        first, second = records(root / "first"), records(root / "second")
        runs = [json.loads((root / name / "runs.jsonl").read_text().splitlines()[-1]) for name in ("first", "second")]

    print(f"wall time: first run {walls[0]:.1f} s (warm-up {runs[0]['warmup']['total_s']:.1f} s), "
          f"second run {walls[1]:.1f} s (warm-up {runs[1]['warmup']['total_s']:.1f} s)\n")
    print(f"{'task':<44} " + " ".join(f"{s:>24}" for s in (*STAGES, "iteration 0 at")) + "  ok")
    failures = 0
    for key in sorted(first):
        a, b = first[key], second.get(key)
        if b is None or a["status"] != "ok" or b["status"] != "ok":
            print(f"{'/'.join(map(str, key)):<44} status {a['status']} / {b and b['status']}")
            failures += 1
            continue
        cells, ok = [], True
        pairs = [(a["timings"][s], b["timings"][s]) for s in STAGES]
        pairs.append((a["history"][0]["elapsed_s"], b["history"][0]["elapsed_s"]) if a["history"] else (0.0, 0.0))
        for x, y in pairs:
            ok &= x <= 1.3 * y + 0.2
            cells.append(f"{x:9.3f} / {y:7.3f} s")
        ok &= pairs[-1][0] < 0.2
        failures += not ok
        print(f"{'/'.join(map(str, key)):<44} " + " ".join(f"{c:>24}" for c in cells) + f"  {'yes' if ok else 'NO'}")
    print(f"\n{len(first) - failures} of {len(first)} tasks within 1.3 x (+0.2 s) of the second run, "
          "iteration 0 under 0.2 s")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
