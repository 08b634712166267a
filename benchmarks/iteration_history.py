"""One run's iterations on a real case: when each ended, its pairs' rmse and fitness, and its pose's error.

    REGPIPE_DATA_DIR=/path/to/stanford python benchmarks/iteration_history.py --only CASES [--voxel] [--registrar SPEC]

CASES are benchmarks/defaults_real.py's (names or prefixes: ``3dmatch``, ``bunny-ear_back``, ``lidar``, ...), each from
its fine stage's start (the identity, or regpipe's fpfh-gnc estimate; not 3dmatch-random, as in benchmarks/stopping.py);
``--voxel`` runs ``Pipeline(sampler="voxel(size=V)")`` with that case's tuned voxel, as its voxel rows do.  After a
warm-up and two untimed runs: the chosen lengths, then per iteration the seconds since the registration began
(the first includes the target's normals), rmse, fitness, pairs, and the rotation (degrees) and translation errors
against the case's reference, to see where a run spends its iterations.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import defaults_real  # noqa: E402  (its path set up first: this checkout's regpipe)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    defaults_real.add_case_options(parser, "3dmatch")
    parser.add_argument("--voxel", action="store_true", help="the case's tuned voxel as the sampler")
    parser.add_argument("--registrar", default=None, help="a registrar spec (default: the pipeline's)")
    args = parser.parse_args()
    available, wanted = defaults_real.asked_cases(parser, args)
    from regpipe import runtime

    runtime.configure()
    for name, case in defaults_real.fine_starts(available, wanted):
        history(name, case, args.voxel, args.registrar)
    return 0


def history(name: str, case, voxel: bool, registrar: str | None) -> None:
    import regpipe

    parts = {"sampler": f"voxel(size={case.tuned['voxel']!r})"} if voxel else {}
    if registrar:
        parts["registrar"] = registrar
    pipeline = regpipe.Pipeline(**parts)
    pipeline.warm_up()
    for _ in range(3):
        report = pipeline.run(case.source.points, case.target.points, initial=case.initial)
    result = report.result
    print(f"{name}: {report.source_points} / {report.target_points} points, {result.iterations} iterations, "
          f"{result.stop_reason}; {report.timings.register_s * 1e3:.1f} ms registering; {result.notes}")
    print(f"chosen: {report.chosen.registrar}")
    print("| iteration | ms | rmse | fitness | pairs | rotation error deg | translation error |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for record in result.history:
        rotation, translation = defaults_real.errors(record.transform, case)
        print(f"| {record.iteration} | {record.elapsed_s * 1e3:.2f} | {record.rmse:.5g} | {record.fitness:.3f} | "
              f"{record.correspondences} | {rotation:.4f} | {translation:.4g} |")
    print(flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
