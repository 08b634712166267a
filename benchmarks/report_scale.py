"""``regpipe report`` on a results folder of many problems: a small real sweep, its records copied under 2,000
problem names (17 MB of results.jsonl), then the report timed.

    python benchmarks/report_scale.py [--problems 2000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = """
[bench]
trials = 2
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
rotation_deg = 10
[pipelines.icp]
sampler = "random(n=1000)"
registrar = "icp(max_iterations=10)"
"""


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=2000)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        config, sweep, big = Path(folder) / "small.toml", Path(folder) / "sweep", Path(folder) / "big"
        config.write_text(CONFIG)
        subprocess.run([sys.executable, "-m", "regpipe", "bench", str(config), "--out", str(sweep), "--no-progress"],
                       check=True, stdout=subprocess.DEVNULL)
        records = [json.loads(line) for line in (sweep / "results.jsonl").read_text().splitlines()]
        big.mkdir()
        with open(big / "results.jsonl", "w") as out:
            for i in range(args.problems):
                for record in records:
                    out.write(json.dumps({**record, "problem": f"p{i:04d}"}) + "\n")
        size = (big / "results.jsonl").stat().st_size
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "regpipe", "report", str(big)], check=True, stdout=subprocess.DEVNULL)
        seconds = time.perf_counter() - start
        pictures = len(list(big.glob("*.png")))
    print(f"{args.problems} problems, {len(records) * args.problems} records ({size / 1e6:.1f} MB): report in "
          f"{seconds:.1f} s, {pictures} PNGs")


if __name__ == "__main__":
    main()
