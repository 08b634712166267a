"""``fpfh-gnc``: compatibility-graph pruning, then graduated non-convexity (GNC-TLS) over FPFH correspondences."""

from __future__ import annotations

import attrs
import numpy as np
from numba import njit

from regpipe.builtins.coarse.base import WEIGHTS_SETTLED, CoarseRegistrar, more_than_one
from regpipe.builtins.coarse.features import MIN_CORRESPONDENCES
from regpipe.component import Component
from regpipe.hookspecs import hookimpl
from regpipe.kit import DegenerateCorrespondences, StopReason, at_least_one, best_fit_transform, positive
from regpipe.memory import check_fits


@njit(cache=True, inline="always")
def _distance(points, i, j):
    """Distance between rows i and j of an N x 3 array (inlined into the loop below)."""
    d0, d1, d2 = points[i, 0] - points[j, 0], points[i, 1] - points[j, 1], points[i, 2] - points[j, 2]
    return np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(cache=True)
def _compatibility(src, dst, bound):
    """The compatibility graph (dense n x n) and each vertex's degree.

    Correspondences i and j are compatible when their pairwise distances in the
    two clouds differ by at most ``bound``: a rigid motion keeps distances.
    """
    n = src.shape[0]
    adjacent = np.zeros((n, n), np.bool_)
    degree = np.zeros(n, np.int64)
    for i in range(n):
        for j in range(i + 1, n):
            if abs(_distance(src, i, j) - _distance(dst, i, j)) <= bound:
                adjacent[i, j] = adjacent[j, i] = True
                degree[i] += 1
                degree[j] += 1
    return adjacent, degree


@njit(cache=True)
def _core_numbers(adjacent, degree):
    """Each vertex's core number, peeling the vertex of least degree one at a time (O(n^2) on the dense graph)."""
    n = adjacent.shape[0]
    degree = degree.copy()
    removed = np.zeros(n, np.bool_)
    core = np.zeros(n, np.int64)
    k = 0
    for _ in range(n):
        v, least = -1, n + 1
        for i in range(n):
            if not removed[i] and degree[i] < least:
                v, least = i, degree[i]
        k = max(k, least)
        core[v] = k
        removed[v] = True
        for u in range(n):
            if adjacent[v, u] and not removed[u]:
                degree[u] -= 1
    return core


@njit(cache=True)
def _greedy_clique(adjacent, order, starts, budget):
    """The largest of up to ``starts`` greedy cliques: from each of the first vertices of ``order``, add every
    vertex of ``order`` compatible with all chosen so far.  Membership mask.

    Tries stop early once ``budget`` adjacency look-ups are spent (after the
    first try), so a large inlier-rich graph costs a bounded time; the count
    is deterministic, so is the answer.
    """
    n = adjacent.shape[0]
    best = np.zeros(n, np.bool_)
    best_size = 0
    members = np.empty(n, np.int64)
    work = 0
    for s in range(min(starts, n)):
        if s > 0 and work > budget:
            break
        first = order[s]
        size = 1
        members[0] = first
        for q in range(n):
            v = order[q]
            if v == first:
                continue
            ok = True
            for m in range(size):
                work += 1
                if not adjacent[v, members[m]]:
                    ok = False
                    break
            if ok:
                members[size] = v
                size += 1
        if size > best_size:
            best_size = size
            best[:] = False
            for m in range(size):
                best[members[m]] = True
    return best


def prune_correspondences(src, dst, bound, starts: int = 1000, budget: int = 200_000_000) -> tuple[np.ndarray, str]:
    """(mask, words): the correspondences of a large clique of the compatibility graph (TEASER++ takes the maximum
    clique; this a greedy approximation): from each of the first ``starts`` vertices of the maximum k-core (by core
    number, then degree), greedily, the largest found within ``budget`` adjacency look-ups."""
    check_fits(len(src) ** 2, f"fpfh-gnc: the compatibility graph of {len(src)} correspondences (max_prune)")
    adjacent, degree = _compatibility(np.ascontiguousarray(src), np.ascontiguousarray(dst), float(bound))
    core = _core_numbers(adjacent, degree)
    k = int(core.max()) if len(core) else 0
    order = np.lexsort((-degree, -core)).astype(np.int64)
    clique = _greedy_clique(adjacent, order, min(starts, int(np.count_nonzero(core == k))), budget)
    return clique, (f"max {k}-core of the compatibility graph: {int(np.count_nonzero(core == k))} correspondences, "
                    f"a greedy clique in it: {int(np.count_nonzero(clique))}; ")


def _gnc_tls(src, dst, bound, factor, max_iterations, tolerance):
    """GNC-TLS (Yang et al. 2020): (R, t, weights, iterations, settled); raises DegenerateCorrespondences."""
    weights = np.ones(len(src))
    rotation, translation = best_fit_transform(src, dst)
    squared_bound = bound * bound
    residuals = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1)
    largest = float(residuals.max())
    if largest <= squared_bound:  # every correspondence an inlier already
        return rotation, translation, weights, 1, True
    mu = squared_bound / max(2.0 * largest - squared_bound, 1e-300)
    for iteration in range(1, max_iterations + 1):
        upper = (mu + 1.0) / mu * squared_bound
        lower = mu / (mu + 1.0) * squared_bound
        with np.errstate(divide="ignore"):
            middle = bound * np.sqrt(mu * (mu + 1.0)) / np.sqrt(residuals) - mu
        new = np.where(residuals >= upper, 0.0, np.where(residuals <= lower, 1.0, middle))
        new = np.clip(np.nan_to_num(new, nan=1.0, posinf=1.0), 0.0, 1.0)
        change = float(np.abs(new - weights).max())
        weights = new
        rotation, translation = best_fit_transform(src, dst, weights)
        residuals = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1)
        if change < tolerance:
            return rotation, translation, weights, iteration, True
        mu *= factor
    return rotation, translation, weights, max_iterations, False


@attrs.frozen(kw_only=True)
class FPFHGNC(CoarseRegistrar):
    """Global registration by graduated non-convexity on truncated least squares (GNC-TLS) over FPFH correspondences.

    Optionally (``prune``) only a large clique of the pairwise-distance
    compatibility graph enters (greedy, inside its maximum k-core).  Deterministic: no sampling.  Stops with
    ``weights-settled`` when no weight changes by ``weight_tolerance``.
    """

    prune: bool = attrs.field(default=True, validator=attrs.validators.instance_of(bool), metadata={
        "doc": "keep only a large clique (greedy, in the max k-core) of the pairwise-distance compatibility graph"})
    max_prune: int = attrs.field(default=10_000, validator=at_least_one, metadata={
        "doc": "most correspondences the compatibility graph is built on (n^2 memory; beyond: an even stride)"})
    gnc_factor: float = attrs.field(default=1.4, validator=more_than_one, metadata={
        "doc": "growth of the GNC control parameter mu each iteration"})
    max_iterations: int = attrs.field(default=1000, validator=at_least_one, metadata={"doc": "most GNC iterations"})
    weight_tolerance: float = attrs.field(default=1e-6, validator=positive, metadata={
        "doc": "stop when no weight changes by this much"})

    def estimate(self, src, dst, threshold):
        chosen = np.arange(len(src))
        detail = ""
        if self.prune:
            if len(chosen) > self.max_prune:  # an even stride through them, deterministic
                chosen = chosen[:: -(-len(chosen) // self.max_prune)]
            members, detail = prune_correspondences(src[chosen], dst[chosen], 2.0 * float(threshold))
            chosen = chosen[members]
        if len(chosen) < MIN_CORRESPONDENCES:
            raise DegenerateCorrespondences(detail + "too few compatible correspondences")
        rotation, translation, weights, iterations, settled = _gnc_tls(
            src[chosen], dst[chosen], float(threshold), float(self.gnc_factor), int(self.max_iterations),
            float(self.weight_tolerance))
        inliers = np.sum((src @ rotation.T + translation - dst) ** 2, axis=1) < threshold * threshold
        reason = WEIGHTS_SETTLED if settled else StopReason.MAX_ITERATIONS.value
        return rotation, translation, inliers, iterations, reason, (
            f"{detail}{int(np.count_nonzero(weights > 0.5))} GNC inliers after {iterations} iterations")


@hookimpl
def regpipe_components():
    return [Component("registrar", "fpfh-gnc", FPFHGNC)]
