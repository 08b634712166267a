"""Fine registrars on real Bunny range scans: every pair that starts within 45 degrees, from the raw scanner frames.

    python benchmarks/scan_accuracy.py [--registrars icp,icp-plane,gicp,open3d-icp-plane,...] [--distance 0.01]

Each registrar runs with ``max_correspondence_distance`` (default 1 cm, 4% of
the Bunny's diagonal) and at most 100 iterations, on the pipeline's default
index, against the bun.conf ground truth (not exact: Open3D's GICP started
from it drifts by up to 2.4 degrees on some pairs).  A run counts as a success
within 1 degree and 1% of the target's diagonal.  Registrars of plugins that
are not installed are skipped.
"""

from __future__ import annotations

from regpipe import runtime; runtime.configure()  # noqa: E702  first: OpenMP runtimes wait passively (regpipe.runtime)

import argparse
import itertools
import sys

import regpipe

SCANS = ["bun000", "bun045", "bun090", "bun180", "bun270", "bun315", "chin", "ear_back", "top2", "top3"]
DEFAULT = "icp,icp-plane,gicp,open3d-icp,open3d-icp-plane,open3d-gicp,small-gicp-gicp,kiss-icp"


def close_pairs(limit_deg: float = 45.0):
    """(source, target, truth) for the scan pairs whose raw frames are within ``limit_deg`` of each other."""
    out = []
    for a, b in itertools.combinations(SCANS, 2):
        truth = regpipe.datasets.relative_pose(b, a)
        if truth.angle_deg <= limit_deg:
            out.append((b, a, truth))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--registrars", default=DEFAULT)
    parser.add_argument("--distance", type=float, default=0.01)
    args = parser.parse_args(argv)
    registry = regpipe.default_registry()
    names = [n for n in args.registrars.split(",") if n in registry.names("registrar")]
    pairs = close_pairs()
    print(f"{len(pairs)} pairs within 45 degrees; max_correspondence_distance {args.distance}; "
          "rotation error deg / translation error % of diagonal\n")
    print(f"{'pair':<22}" + "".join(f"{n:>20}" for n in names))
    successes = {n: 0 for n in names}
    for source_name, target_name, truth in pairs:
        source = regpipe.datasets.load(f"stanford-bunny-scans/{source_name}")
        target = regpipe.datasets.load(f"stanford-bunny-scans/{target_name}")
        cells = []
        for name in names:
            spec = f"{name}(max_correspondence_distance={args.distance!r}, max_iterations=100)"
            report = regpipe.Pipeline(registrar=spec).run(source, target, ground_truth=truth)
            e = report.error
            successes[name] += e.rotation_deg < 1.0 and e.translation_rel < 0.01
            cells.append(f"{e.rotation_deg:.3f} / {100 * e.translation_rel:.2f}")
        label = f"{source_name}->{target_name} ({truth.angle_deg:.0f})"
        print(f"{label:<22}" + "".join(f"{c:>20}" for c in cells))
        sys.stdout.flush()
    print(f"{'success (1 deg, 1%)':<22}" + "".join(f"{f'{successes[n]} of {len(pairs)}':>20}" for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
