"""Compare a few pipelines on one problem: the Bunny against a copy moved by 15 degrees.

    python examples/compare_pipelines.py

Prints one row per pipeline: error against the known transform, iterations, and
wall time per stage, all measured in the same run.
"""

import numpy as np

import regpipe

bunny = regpipe.datasets.load("stanford-bunny")
truth = regpipe.RigidTransform.from_rotvec(
    np.deg2rad(15) * np.array([1.0, 2.0, 3.0]) / np.sqrt(14), 0.02 * bunny.diagonal * np.array([1.0, 0.0, 0.0])
)
target = bunny.transformed(truth)

pipelines = {
    "full clouds": regpipe.Pipeline(registrar="icp(max_iterations=100)"),
    "random 5,000": regpipe.Pipeline(sampler="random(n=5000)", registrar="icp(max_iterations=100)"),
    "voxel 2 mm": regpipe.Pipeline(sampler="voxel(size=0.002)", registrar="icp(max_iterations=100)"),
    "voxel source, full target": regpipe.Pipeline(
        sampler="voxel(size=0.002)", target_sampler="identity", registrar="icp(max_iterations=100)"
    ),
}

print(f"{'pipeline':28} {'rot err [deg]':>14} {'trans err':>10} {'iters':>6} {'sample':>8} {'register':>9}")
for name, pipeline in pipelines.items():
    report = pipeline.run(bunny, target, ground_truth=truth, seed=0)
    e, t = report.error, report.timings
    print(f"{name:28} {e.rotation_deg:14.2e} {e.translation_rel:10.1e} {report.result.iterations:6d} "
          f"{t.sample_s:7.3f}s {t.register_s:8.3f}s")
