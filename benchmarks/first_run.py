"""A new user's first run: compile (warm-up) seconds of each built-in component, and the first `regpipe run`.

    python benchmarks/first_run.py [--components NAME,...] [--repeats 1] [--kernels] [--json OUT]

Each measurement is a fresh process with an empty numba cache (``NUMBA_CACHE_DIR`` a new empty folder), as on a
machine that has never run regpipe: the warm-up of one component (what the pipeline runs before timing it, see
regpipe.kit.warmup), then the wall time of the README's first command (the default pipeline on two Bunny scans)
and of ``import regpipe``, ``regpipe --help`` and ``regpipe plugins``. Also the same warm-ups with the cache
filled (a second run), to show what loading the cache costs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

# (kind, spec): every built-in component whose first call compiles or loads kernels
COMPONENTS = [
    ("index", "warm-kdtree"), ("index", "kdtree"), ("index", "brute"), ("index", "delaunay"),
    ("sampler", "random(n=1000)"), ("sampler", "voxel(size=0.01)"), ("sampler", "lloyd(n=1000)"),
    ("registrar", "icp"), ("registrar", "icp-plane"), ("registrar", "gicp"),
    ("registrar", "fpfh-ransac"), ("registrar", "fpfh-gnc"),
]

WARM = """
import collections, json, sys, time
start = time.perf_counter()
from numba.core import event
import regpipe
from regpipe.kit.warmup import warm_up, watch

kernels, started = collections.defaultdict(float), {}


class Kernels(event.Listener):  # seconds per regpipe kernel, nested compilations included (numba's events)
    def on_start(self, ev):
        started[id(ev.data["dispatcher"]), str(ev.data["args"])] = time.perf_counter()

    def on_end(self, ev):
        function = ev.data["dispatcher"].py_func
        key = (id(ev.data["dispatcher"]), str(ev.data["args"]))
        kernels[function.__module__ + "." + function.__qualname__] += time.perf_counter() - started.pop(key)


kind, spec = sys.argv[1], sys.argv[2]
component = regpipe.default_registry().create(kind, spec)
with watch() as watched, event.install_listener("numba:compile", Kernels()):
    seconds = warm_up(component)
ours = {name: round(s, 2) for name, s in sorted(kernels.items(), key=lambda kv: -kv[1]) if name.startswith("regpipe")}
print(json.dumps({"warm_up_s": seconds, "compiled": watched.compiled, "process_s": time.perf_counter() - start,
                  "kernels": ours}))
"""

FIRST_RUN = ["run", "dataset:stanford-bunny-scans/bun045", "dataset:stanford-bunny-scans/bun000"]


def timed(command: list[str], env: dict) -> float:
    start = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def warm_up(kind: str, spec: str, cache: str) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    done = subprocess.run([sys.executable, "-c", WARM, kind, spec], env=env, check=True, capture_output=True,
                          text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--components", help="comma-separated specs to measure (default: all built-ins)")
    parser.add_argument("--repeats", type=int, default=1, help="cold measurements of each (medians are shown)")
    parser.add_argument("--json", help="also write the rows to this file (what, kind, cold_s, warm_s)")
    parser.add_argument("--kernels", action="store_true",
                        help="also list each regpipe kernel's cold compile seconds (nested ones included in their caller's)")
    args = parser.parse_args()
    chosen = COMPONENTS if not args.components else [
        (kind, spec) for kind, spec in COMPONENTS if spec.split("(")[0] in args.components.split(",")]
    regpipe_cli = [sys.executable, "-m", "regpipe"]
    rows = []
    print("| what | cold (empty cache) s | warm (cache filled) s | kernels compiled |")
    print("|---|---|---|---|")
    for kind, spec in chosen:
        cold, warm, compiled, kernels = [], [], 0, {}
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as cache:
                first = warm_up(kind, spec, cache)
                second = warm_up(kind, spec, cache)
            cold.append(first["warm_up_s"])
            warm.append(second["warm_up_s"])
            compiled, kernels = first["compiled"], first["kernels"]
        rows.append({"what": f"{kind} `{spec}` warm-up", "kind": "warm-up", "cold_s": sorted(cold)[len(cold) // 2],
                     "warm_s": sorted(warm)[len(warm) // 2], "compiled": compiled})
        print(f"| {rows[-1]['what']} | {rows[-1]['cold_s']:.2f} | {rows[-1]['warm_s']:.2f} | {compiled} |", flush=True)
        if args.kernels and kernels:
            print("|  " + ", ".join(f"{name.rsplit('.', 1)[-1]} {s:.2f}" for name, s in kernels.items()) + " | | | |")
    for label, kind, command in (("`regpipe " + " ".join(FIRST_RUN) + "`", "first run", regpipe_cli + FIRST_RUN),
                                 ("`import regpipe`", "import", [sys.executable, "-c", "import regpipe"]),
                                 ("`regpipe --help`", "help", regpipe_cli + ["--help"]),
                                 ("`regpipe plugins`", "plugins", regpipe_cli + ["plugins"])):
        cold, warm = [], []
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as cache:
                env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                cold.append(timed(command, env))
                warm.append(timed(command, env))
        rows.append({"what": f"{label}, wall", "kind": kind, "cold_s": sorted(cold)[len(cold) // 2],
                     "warm_s": sorted(warm)[len(warm) // 2]})
        print(f"| {rows[-1]['what']} | {rows[-1]['cold_s']:.2f} | {rows[-1]['warm_s']:.2f} | |", flush=True)
    if args.json:
        with open(args.json, "w") as out:
            json.dump({"rows": rows}, out, indent=1)


if __name__ == "__main__":
    main()
