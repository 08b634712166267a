"""``fpfh-ransac``: RANSAC over FPFH correspondences (3-point samples, edge-length and distance checks)."""

from __future__ import annotations

import attrs
import numpy as np

from regpipe.builtins.coarse import _ransac  # C, built by pip install: the sampling loop
from regpipe.builtins.coarse.base import CONFIDENCE, CoarseRegistrar
from regpipe.component import Component
from regpipe.hookspecs import hookimpl
from regpipe.kit import DegenerateCorrespondences, StopReason, at_least_one, best_fit_transform, fraction_below_one, seed_value

#: Point checks (samples x correspondences) of one call of the RANSAC kernel: about 20-50 ms. Between calls the
#: interpreter runs, so Ctrl-C and SIGTERM stop even a run of 2^62 iterations within a second.
BATCH_WORK = 20_000_000
#: Most samples of one call: their random numbers are drawn before it (24 bytes a sample).
BATCH_SAMPLES = 100_000


@attrs.frozen(kw_only=True)
class FPFHRansac(CoarseRegistrar):
    """Global registration by RANSAC over FPFH correspondences (3-point samples, edge-length and distance checks).

    Seeded: the same seed gives the same estimate.  Stops with ``confidence``
    when the best inlier ratio makes further samples pointless, else after
    ``max_iterations`` samples; the best hypothesis's inliers are then fitted
    in closed form (Kabsch).
    """

    max_iterations: int = attrs.field(default=100_000, validator=at_least_one, metadata={
        "doc": "most 3-correspondence samples"})
    confidence: float = attrs.field(default=0.999, validator=fraction_below_one, metadata={
        "doc": "stop once a sample of inliers only would have been drawn with this probability"})
    edge_length_ratio: float = attrs.field(default=0.9, validator=fraction_below_one, metadata={
        "doc": "a sample's pairwise distances in the two clouds must agree within this ratio"})
    seed: int = attrs.field(default=0, validator=seed_value, metadata={"doc": "random seed of the sampling"})

    def estimate(self, src, dst, threshold):
        src, dst = np.ascontiguousarray(src, dtype=np.float64), np.ascontiguousarray(dst, dtype=np.float64)
        state = np.array([0, self.max_iterations, 0, 0], dtype=np.int64)
        rotation, translation = np.eye(3), np.zeros(3)
        batch = min(max(1, BATCH_WORK // max(len(src), 1)), BATCH_SAMPLES)
        rng = np.random.default_rng(self.seed)
        while state[_ransac.ITERATION] < state[_ransac.NEEDED]:  # back in Python between batches: signals are handled
            draws = rng.random((min(batch, int(state[_ransac.NEEDED] - state[_ransac.ITERATION])), 3))
            _ransac.ransac(src, dst, float(threshold), float(self.edge_length_ratio), float(self.confidence), draws,
                           state, rotation, translation)
        iterations, best, hypotheses = (int(state[k]) for k in (_ransac.ITERATION, _ransac.BEST, _ransac.HYPOTHESES))
        if best == 0:
            raise DegenerateCorrespondences(f"no sample of {iterations} passed the edge-length and distance checks")
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        rotation, translation = best_fit_transform(src[inliers], dst[inliers])
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        reason = CONFIDENCE if iterations < self.max_iterations else StopReason.MAX_ITERATIONS.value
        return rotation, translation, inliers, iterations, reason, (
            f"{best} inliers of the best sample, {hypotheses} hypotheses scored in {iterations} samples")


@hookimpl
def regpipe_components():
    return [Component("registrar", "fpfh-ransac", FPFHRansac)]
