"""Point-to-point ICP (Besl & McKay 1992) on any neighbour index, written on regpipe.kit's ICP loop.

The loop's generic step (pair arrays, then a weighted fit) is replaced by one
compiled pass that sums the pairs' moments: no pair arrays, one read of the
points per iteration.  The pass is regpipe.kit.reduction's pair walk with
this module's factor, :func:`point_to_point`.
"""

from __future__ import annotations

import math

import attrs
import numpy as np
from numba import njit

from regpipe.component import Component
from regpipe.errors import PluginError
from regpipe.hookspecs import hookimpl
from regpipe.kit import ICPLoop, Matches, Pairing, fit_from_moments, index_name, nearest
from regpipe.kit.icp import WIDE_POINTS, wide_points_field
from regpipe.kit.reduction import reduce_pairs, sum_pairs


@njit(inline="always")
def point_to_point(acc, moved, i, target, j, centre):
    """The point-to-point factor (regpipe.kit.reduction): one pair's moments about ``centre``.

    Adds [squared distance, source (3), target (3), source x target (9,
    row-major)]: 16 sums; every pair counts.  Coordinates are taken about
    ``centre`` (a point near the clouds), so the sums lose no precision far
    from the origin.  Distances are recomputed from the points, so they are
    exact whatever the index reports.
    """
    s0, s1, s2 = moved[i, 0] - centre[0], moved[i, 1] - centre[1], moved[i, 2] - centre[2]
    t0, t1, t2 = target[j, 0] - centre[0], target[j, 1] - centre[1], target[j, 2] - centre[2]
    d0, d1, d2 = s0 - t0, s1 - t1, s2 - t2
    acc[0] += d0 * d0 + d1 * d1 + d2 * d2
    acc[1] += s0
    acc[2] += s1
    acc[3] += s2
    acc[4] += t0
    acc[5] += t1
    acc[6] += t2
    acc[7] += s0 * t0
    acc[8] += s0 * t1
    acc[9] += s0 * t2
    acc[10] += s1 * t0
    acc[11] += s1 * t1
    acc[12] += s1 * t2
    acc[13] += s2 * t0
    acc[14] += s2 * t1
    acc[15] += s2 * t2
    return True


@njit(nogil=True, cache=True)
def _moment_chunks(moved, target, indices, centre, partial, counts, first, last):
    reduce_pairs(point_to_point, 16, moved, target, indices, centre, partial, counts, first, last)


def _pair_moments(moved, target, indices, centre):
    """One pass over the pairs (row >= 0): everything the fit and the rmse need.

    Returns the 16 sums of :func:`point_to_point`, the pair count and how many
    rows lie outside [-1, len(target)), an index's broken answer.
    """
    return sum_pairs(_moment_chunks, 16, len(indices), moved, target, indices, centre)


@attrs.frozen
class MomentMatches(Matches):
    """Matches summarised by their moments (see _pair_moments): what the closed-form fit needs."""

    source_mean: np.ndarray = None  # of the paired, moved source points
    target_mean: np.ndarray = None
    cross: np.ndarray = None  # sum (s - s_mean)(t - t_mean)^T / count


@njit(cache=True)  # once per iteration: numpy's per-call overhead on 3-vectors would cost more than the sums
def _summarise(moments, count, centre):
    """Rmse, means and cross-covariance from the sums of _pair_moments over ``count`` pairs, about ``centre``.

    Plain loops (no numpy calls to compile)."""
    s_mean = np.empty(3)
    t_mean = np.empty(3)
    cross = np.zeros((3, 3))
    if count == 0:
        for r in range(3):
            s_mean[r] = t_mean[r] = centre[r]
        return 0.0, s_mean, t_mean, cross
    for r in range(3):
        s_mean[r] = moments[1 + r] / count
        t_mean[r] = moments[4 + r] / count
    for r in range(3):
        for c in range(3):
            cross[r, c] = moments[7 + 3 * r + c] / count - s_mean[r] * t_mean[c]
    for r in range(3):
        s_mean[r] += centre[r]
        t_mean[r] += centre[r]
    return math.sqrt(moments[0] / count), s_mean, t_mean, cross


@attrs.frozen(kw_only=True)
class PointToPointICP(ICPLoop):
    """Point-to-point ICP: nearest-neighbour pairs, distance rejection, closed-form SVD update.

    Stops at the first of: rmse and fitness change by less than their relative
    tolerances; an update moves the source points by less than
    ``min_motion_rel`` times the target diagonal (RMS); ``max_iterations``;
    ``max_time_s`` seconds spent (checked after each iteration); fewer than 3 correspondences or collinear ones (not converged).
    """

    wide_points: int = wide_points_field(WIDE_POINTS)

    def match(self, pairing: Pairing) -> Matches:
        moved, target, index = pairing.moved, pairing.target, pairing.index
        _, rows = nearest(index, moved, pairing.bound, pairing.hint)
        # the moments about a point near the clouds: precision far from the origin
        centre = moved[0] if len(moved) else np.zeros(3)
        moments, count, bad = _pair_moments(moved, target, rows, centre)
        if bad:
            raise PluginError(f"index {index_name(index)} returned rows outside [-1, {len(target)})")
        rmse, source_mean, target_mean, cross = _summarise(moments, count, centre)
        return MomentMatches(rows, int(count), rmse, source_mean=source_mean, target_mean=target_mean, cross=cross)

    def update(self, matches: MomentMatches) -> tuple[np.ndarray, np.ndarray]:
        return fit_from_moments(matches.source_mean, matches.target_mean, matches.cross)


@hookimpl
def regpipe_components():
    return [Component("registrar", "icp", PointToPointICP, aliases=("icp-point-to-point",))]
