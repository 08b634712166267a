"""Main-process memory of a sweep of a million trials: its peak RSS when the first 200 tasks are recorded.

    python benchmarks/sweep_memory.py            # peak RSS, seconds and tasks recorded, then Ctrl-C to the sweep

Tasks are streamed to the workers (regpipe/bench/runner.py), so the figure does not grow with the trial count.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = """
[bench]
trials = 1000000
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
base_sampler = "random(n=500)"
rotation_deg = 5
[pipelines.tiny]
sampler = "identity"
registrar = "icp(max_iterations=2)"
"""


def main(tasks: int = 200, limit_s: float = 300.0) -> None:
    with tempfile.TemporaryDirectory() as folder:
        config, out = Path(folder) / "million.toml", Path(folder) / "out"
        config.write_text(CONFIG)
        process = subprocess.Popen([sys.executable, "-m", "regpipe", "bench", str(config), "--out", str(out),
                                    "--workers", "2", "--no-progress"], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        peak, start, recorded = 0, time.perf_counter(), 0
        results = out / "results.jsonl"
        while time.perf_counter() - start < limit_s and process.poll() is None and recorded < tasks:
            with open(f"/proc/{process.pid}/status") as status:
                peak = max(peak, next(int(line.split()[1]) for line in status if line.startswith("VmHWM")))
            recorded = sum(1 for _ in open(results)) if results.exists() else 0
            time.sleep(0.2)
        seconds = time.perf_counter() - start
        process.send_signal(signal.SIGINT)
        process.wait(60)
    print(f"main process peak RSS {peak / 1024:.0f} MB, {recorded} tasks recorded after {seconds:.1f} s")


if __name__ == "__main__":
    if not os.path.exists("/proc/self/status"):
        sys.exit("needs /proc (Linux)")
    main()
