"""``fpfh-ransac``: RANSAC over FPFH correspondences (3-point samples, edge-length and distance checks)."""

from __future__ import annotations

import math

import attrs
import numpy as np
from numba import njit

from regpipe.builtins.coarse.base import CONFIDENCE, CoarseRegistrar, point_distance
from regpipe.component import Component
from regpipe.hookspecs import hookimpl
from regpipe.kit import DegenerateCorrespondences, StopReason, at_least_one, best_fit_transform, fraction_below_one, seed_value
from regpipe.kit.alignment import FITTED, try_fit_from_moments


@njit(cache=True)
def _kabsch3(a, b):
    """R, t mapping the three rows of ``a`` onto those of ``b`` (least squares), ok False for a degenerate sample."""
    ma = np.empty(3)  # plain loops throughout: array expressions cost seconds of compilation
    mb = np.empty(3)
    for c in range(3):
        ma[c] = (a[0, c] + a[1, c] + a[2, c]) / 3.0
        mb[c] = (b[0, c] + b[1, c] + b[2, c]) / 3.0
    h = np.zeros((3, 3))
    for i in range(3):
        for r in range(3):
            for c in range(3):
                h[r, c] += (a[i, r] - ma[r]) * (b[i, c] - mb[c])
    rotation, translation, failure = try_fit_from_moments(ma, mb, h)
    return rotation, translation, failure == FITTED


@njit(cache=True)
def _count_inliers(src, dst, rotation, translation, squared_threshold):
    count = 0
    for i in range(src.shape[0]):
        x = src[i]
        e0 = rotation[0, 0] * x[0] + rotation[0, 1] * x[1] + rotation[0, 2] * x[2] + translation[0] - dst[i, 0]
        e1 = rotation[1, 0] * x[0] + rotation[1, 1] * x[1] + rotation[1, 2] * x[2] + translation[1] - dst[i, 1]
        e2 = rotation[2, 0] * x[0] + rotation[2, 1] * x[1] + rotation[2, 2] * x[2] + translation[2] - dst[i, 2]
        if e0 * e0 + e1 * e1 + e2 * e2 < squared_threshold:
            count += 1
    return count


#: Point checks (samples x correspondences) of one call of the RANSAC kernel: about 20-50 ms. Between calls the
#: interpreter runs, so Ctrl-C and SIGTERM stop even a run of 2^62 iterations within a second.
BATCH_WORK = 20_000_000
_ITERATION, _NEEDED, _BEST, _HYPOTHESES = range(4)  # the kernel's state, carried from one batch to the next


@njit(cache=True)
def _ransac(src, dst, threshold, edge_ratio, confidence, seed, state, best_r, best_t, until):
    """Seeded 3-point RANSAC from the iteration ``state`` holds to ``until`` (or fewer, when confidence is reached):
    ``state`` (iteration, iterations needed, best inlier count, valid hypotheses) and the best rotation and
    translation are updated in place.  The generator is seeded at iteration 0 and carries on after that, so a
    run in batches draws the samples a run in one call would."""
    if state[_ITERATION] == 0:
        np.random.seed(seed)
    n = src.shape[0]
    squared = threshold * threshold
    best = state[_BEST]
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    idx = np.empty(3, np.int64)
    needed = state[_NEEDED]
    iteration = state[_ITERATION]
    hypotheses = state[_HYPOTHESES]
    log_miss = math.log(1.0 - confidence)
    while iteration < min(needed, until):
        iteration += 1
        idx[0] = np.random.randint(n)
        idx[1] = np.random.randint(n - 1)
        if idx[1] >= idx[0]:
            idx[1] += 1
        idx[2] = np.random.randint(n - 2)
        low, high = min(idx[0], idx[1]), max(idx[0], idx[1])
        if idx[2] >= low:
            idx[2] += 1
        if idx[2] >= high:
            idx[2] += 1
        for r in range(3):
            for c in range(3):
                a[r, c] = src[idx[r], c]
                b[r, c] = dst[idx[r], c]
        ok = True
        for p in range(3):  # edge lengths agree (Open3D's CorrespondenceCheckerBasedOnEdgeLength)
            q = (p + 1) % 3
            ls = point_distance(a, p, q)
            ld = point_distance(b, p, q)
            if ls < edge_ratio * ld or ld < edge_ratio * ls:
                ok = False
                break
        if not ok:
            continue
        rotation, translation, fitted = _kabsch3(a, b)
        if not fitted:
            continue
        for r in range(3):  # the sample itself lands within the threshold (CorrespondenceCheckerBasedOnDistance)
            gap = 0.0
            for c in range(3):
                e = (rotation[c, 0] * a[r, 0] + rotation[c, 1] * a[r, 1] + rotation[c, 2] * a[r, 2] + translation[c]
                     - b[r, c])
                gap += e * e
            if gap >= squared:
                ok = False
                break
        if not ok:
            continue
        hypotheses += 1
        count = _count_inliers(src, dst, rotation, translation, squared)
        if count > best:
            best = count
            best_r[:, :] = rotation
            best_t[:] = translation
            ratio = count / n
            hit = ratio * ratio * ratio
            if hit >= 1.0:
                needed = iteration
            elif hit > 0.0:
                estimate = log_miss / math.log(1.0 - hit)
                if estimate < needed:
                    needed = max(iteration, int(math.ceil(estimate)))
    state[_ITERATION], state[_NEEDED], state[_BEST], state[_HYPOTHESES] = iteration, needed, best, hypotheses


def _numba_seed(seed: int) -> int:
    """A 32-bit seed for numba's generator (np.random.seed there takes no more), drawn from any seed >= 0."""
    return int(np.random.SeedSequence(int(seed)).generate_state(1)[0])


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
        src, dst = np.ascontiguousarray(src), np.ascontiguousarray(dst)
        state = np.array([0, self.max_iterations, 0, 0], dtype=np.int64)
        rotation, translation = np.eye(3), np.zeros(3)
        batch = max(1, BATCH_WORK // max(len(src), 1))
        seed = _numba_seed(self.seed)
        while state[_ITERATION] < state[_NEEDED]:  # back in Python between batches: signals are handled here
            _ransac(src, dst, float(threshold), float(self.edge_length_ratio), float(self.confidence), seed, state,
                    rotation, translation, min(int(state[_ITERATION]) + batch, int(state[_NEEDED])))
        iterations, best, hypotheses = (int(state[k]) for k in (_ITERATION, _BEST, _HYPOTHESES))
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
