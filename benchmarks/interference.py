"""Do libraries sharing a process slow each other down? regpipe / Open3D time ratios, three ways.

    python benchmarks/interference.py [--repeats 15] [--only lidar,bunny] [--no-passive | --both] [--json OUT]

Contenders: regpipe's default pipeline ``regpipe.Pipeline()`` (icp-plane, no parameter given) and
``regpipe.Pipeline(registrar="icp")``, against Open3D's point-to-plane ICP (``estimate_normals()`` with its default
30 neighbours, then ``registration_icp`` with ``TransformationEstimationPointToPlane``, 30 iterations, every other
stopping rule off, the bound regpipe's default starts from: 10% of the target's diagonal).  Problems: ``lidar``,
benchmarks/lidar_rings.py's ``pair()`` (a VLP-16 street scan pair) through its ``voxelised()`` (0.25 m voxels);
``bunny``, the bundled Stanford Bunny (35,947 points) against a copy moved by 15 degrees and 2% of its diagonal
(benchmarks/icp_dragon.py's ``problem``).  Times are wall seconds of the algorithm alone: regpipe's ``total_s``
(sampling, index build, registration; the numba warm-up apart), Open3D's normals and ICP (its clouds built before).

Ways, in three worker processes (this script with ``--worker``) started for each variant, each warmed up first
(``Pipeline.warm_up()``, one untimed run of every contender on every problem), driven in rounds that interleave the
ways so that drifting load falls on all of them alike; medians of ``--repeats`` rounds:

- ``one process``: regpipe and Open3D alternating back to back in one process (regpipe default, Open3D, regpipe
  icp, Open3D), every plugin loaded (as a Pipeline() loads them: kiss_matcher's libgomp among them);
- ``separate``: the same order, regpipe in its own process (built-ins only, REGPIPE_DISABLE_PLUGIN_AUTOLOAD=1: no
  other library's runtime loaded) and Open3D in another, ``--gap`` seconds between runs in different processes;
- ``... + busy``: both again with one CPU-bound process beside them (``python -c 'while True: pass'``).

The ratio is regpipe's median over Open3D's; "vs separate" compares each way's ratio with the separate-process one
under the same load (``one process + busy`` with ``separate + busy``: each library alone slows by its own amount
beside a busy process, and that is not interference between them; the goal: one process within 10%,
beside a busy process within 25%).  The
workers run with regpipe.runtime's settings (regpipe.runtime.configure, this script's first line, and
``import regpipe``); ``--no-passive`` runs them without (the libraries' own defaults: libgomp spins about 3 ms after
each parallel region), ``--both`` runs both.  The machine's load (os.getloadavg) is printed for each variant, quiet
and busy.  docs/benchmarks.md ("Libraries in one process") has the figures.
"""

from regpipe import runtime; runtime.configure()  # noqa: E702  first: before any OpenMP runtime loads

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ITERATIONS = 30
PROBLEMS = ("lidar", "bunny")
REGPIPE = {"default": {}, "icp": {"registrar": "icp"}}


# the worker: one process, some contenders, driven by the parent over stdin / stdout --------------------------------
def problems(only):
    sys.path.insert(0, str(HERE))
    import regpipe
    from icp_dragon import problem as moved
    from lidar_rings import pair, voxelised

    made = {}
    if "lidar" in only:
        source, target, _ = pair()
        made["lidar"] = voxelised(source, target)
    if "bunny" in only:
        bunny = regpipe.datasets.load("stanford-bunny")
        made["bunny"] = (bunny, moved(bunny)[1])
    return made


def open3d_runner(source, target):
    sys.path.insert(0, str(HERE))
    from icp_dragon import load_open3d

    o3d = load_open3d()
    registration = o3d.pipelines.registration
    criteria = registration.ICPConvergenceCriteria(relative_fitness=0.0, relative_rmse=0.0, max_iteration=ITERATIONS)
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(source.points)))
    bound = 0.1 * target.diagonal

    def run() -> float:
        b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(target.points)))  # normals anew each run
        start = time.perf_counter()
        b.estimate_normals()
        registration.registration_icp(a, b, bound, np.eye(4), registration.TransformationEstimationPointToPlane(),
                                      criteria)
        return time.perf_counter() - start

    return run


def regpipe_runner(source, target, **spec):
    import regpipe

    pipeline = regpipe.Pipeline(**spec)
    pipeline.warm_up()
    return lambda: pipeline.run(source, target).timings.total_s


def worker(libraries: str, only: list[str]) -> None:
    """Warm up, say so (one JSON line), then for each line ``[problem, contender, ...]`` run those back to back and
    answer their seconds (one JSON line), until stdin closes."""
    runners: dict[tuple[str, str], object] = {}
    points = {}
    for name, (source, target) in problems(only).items():
        points[name] = [len(source), len(target)]
        if libraries in ("both", "regpipe"):
            for contender, spec in REGPIPE.items():
                runners[name, contender] = regpipe_runner(source, target, **spec)
        if libraries in ("both", "open3d"):
            runners[name, "open3d"] = open3d_runner(source, target)
    for run in runners.values():  # warm-up: numba compiled or loaded, its pool started; Open3D's first call
        run()
    out = sys.stdout
    out.write(json.dumps({"points": points, "runtime": runtime.in_effect(), "loaded": list(runtime.loaded_runtimes())})
              + "\n")
    out.flush()
    for line in sys.stdin:
        problem, *contenders = json.loads(line)
        out.write(json.dumps([runners[problem, c]() for c in contenders]) + "\n")
        out.flush()


# the parent: workers, rounds, the table ----------------------------------------------------------------------------
class Worker:
    def __init__(self, libraries: str, only: list[str], passive: bool):
        env = dict(os.environ)
        if not passive:  # the libraries' own defaults: what configure set here is taken back, and not set again
            for name in runtime.state().set if runtime.state() else ():
                env.pop(name, None)
            env["REGPIPE_KEEP_RUNTIMES"] = "1"
        if libraries == "regpipe":  # regpipe alone: built-ins only, no plugin's library (nor its runtime) loaded
            env["REGPIPE_DISABLE_PLUGIN_AUTOLOAD"] = "1"
        self.process = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", libraries, "--only", ",".join(only)],
            env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.libraries = libraries

    def ready(self) -> dict:
        line = self.process.stdout.readline()
        if not line:
            raise SystemExit(f"the {self.libraries} worker died while starting (exit {self.process.wait()})")
        return json.loads(line)

    def run(self, problem: str, *contenders: str) -> list[float]:
        self.process.stdin.write(json.dumps([problem, *contenders]) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise SystemExit(f"the {self.libraries} worker died (exit {self.process.wait()})")
        return json.loads(line)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=60)


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def measure(only: list[str], repeats: int, passive: bool, gap_s: float) -> dict:
    """Every way of one variant, in rounds that interleave them, so drifting load falls on all alike."""
    workers = {name: Worker(name, only, passive) for name in ("both", "regpipe", "open3d")}
    info = {name: w.ready() for name, w in workers.items()}
    order = [c for pair in zip(REGPIPE, ["open3d"] * len(REGPIPE)) for c in pair]  # default, open3d, icp, open3d
    times = {(way, p): {} for way in WAYS for p in only}
    loads = {}
    try:
        for busy in (False, True):
            neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
            try:
                time.sleep(1.0 if busy else 0.0)
                before = load()
                for _ in range(repeats):
                    for problem in only:
                        one, separate = ("one process + busy", "separate + busy") if busy else WAYS[:2][::-1]
                        # one process: regpipe runs each right after an Open3D run, back to back
                        for c, s in zip(order, workers["both"].run(problem, *order)):
                            times[one, problem].setdefault(c, []).append(s)
                        time.sleep(gap_s)
                        # separate processes: the same order, a pause between processes (their pools asleep)
                        for c in order:
                            w = workers["open3d" if c == "open3d" else "regpipe"]
                            times[separate, problem].setdefault(c, []).append(w.run(problem, c)[0])
                            time.sleep(gap_s)
                loads[busy] = (before, load())
            finally:
                if neighbour is not None:
                    neighbour.kill()
                    neighbour.wait()
    finally:
        for w in workers.values():
            w.close()
    medians = {key: {c: float(np.median(v)) for c, v in found.items()} for key, found in times.items()}
    return {"medians": medians, "loads": loads, "workers": info, "times": times}


WAYS = ("separate", "one process", "separate + busy", "one process + busy")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--only", default=",".join(PROBLEMS), help="comma list of: " + ", ".join(PROBLEMS))
    variant = parser.add_mutually_exclusive_group()
    variant.add_argument("--no-passive", action="store_true",
                         help="workers without regpipe.runtime's settings (the libraries' own wait policies)")
    variant.add_argument("--both", action="store_true", help="with regpipe.runtime's settings, then without")
    parser.add_argument("--gap", type=float, default=0.05,
                        help="seconds between runs in different processes (default 0.05: pools fall asleep)")
    parser.add_argument("--json", help="write the medians, every time and each worker's runtime settings here")
    parser.add_argument("--worker", choices=("both", "regpipe", "open3d"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    only = [p.strip() for p in args.only.split(",") if p.strip()]
    if args.worker:
        worker(args.worker, only)
        return 0

    variants = [True, False] if args.both else [not args.no_passive]
    print(f"{os.cpu_count()} logical cores; medians of {args.repeats}; load (1/5/15 min) at start {load()}; "
          f"this process: {runtime.state().line() if runtime.state() else '-'}\n")
    out = []
    for passive in variants:
        found = measure(only, args.repeats, passive, args.gap)
        settings = {k: v for k, v in found["workers"]["both"]["runtime"].items() if k in runtime.RUNTIME_VARIABLES and v}
        label = "with regpipe.runtime" if passive else "without (--no-passive: the libraries' defaults)"
        print(f"{label}: workers' {', '.join(f'{k}={v}' for k, v in settings.items()) or 'nothing set'}; numba layer "
              f"{found['workers']['both']['runtime']['numba_threading_layer']}; load quiet "
              f"{' -> '.join(found['loads'][False])}, busy {' -> '.join(found['loads'][True])}")
        print(f"{'problem':<7} {'points':>13} {'way':<19} {'regpipe':<8} {'s':>7} {'Open3D s':>9} {'ratio':>6} "
              f"{'vs separate':>12}")
        for problem in only:
            points = "/".join(str(n) for n in found["workers"]["both"]["points"][problem])
            def ratios(way):
                m = found["medians"][way, problem]
                return {c: m[c] / m["open3d"] for c in REGPIPE}

            for way in WAYS:
                m = found["medians"][way, problem]
                reference = ratios("separate + busy" if "busy" in way else "separate")  # under the same load
                for contender in REGPIPE:
                    ratio = m[contender] / m["open3d"]
                    versus = ratio / reference[contender] - 1.0
                    print(f"{problem:<7} {points:>13} {way:<19} {contender:<8} {m[contender]:7.4f} {m['open3d']:9.4f} "
                          f"{ratio:6.2f} {versus:+11.0%}")
                    out.append({"problem": problem, "points": points, "way": way, "passive": passive,
                                "contender": contender, "regpipe_s": m[contender], "open3d_s": m["open3d"],
                                "ratio": ratio, "vs_separate": versus,
                                "times": found["times"][way, problem],
                                "load": found["loads"]["busy" in way]})
        out.append({"passive": passive, "workers": found["workers"]})
        print()
        sys.stdout.flush()
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
