"""Point-to-plane ICP (Chen & Medioni 1991; the linearised step of Low 2004), on regpipe.kit's ICP loop.

Each pair's residual is its distance along the target's normal, so a source
point may slide along the surface: on real scans that is what lets the
overlap settle where point-to-point pairs drag it.  Target normals come from
the cloud (PLY nx/ny/nz) when it has them, otherwise from PCA over each
target point's ``normal_neighbours`` nearest neighbours (within
``normal_radius``, if set), found by the pipeline's index; that estimate is
part of the registration's time.  A
robust kernel reweights the pairs each iteration (IRLS on the point-to-plane
residual).  Each iteration's normal equations are regpipe.kit.reduction's pair
walk with this module's factor, :func:`point_to_plane`.
"""

from __future__ import annotations

import attrs
import numpy as np
from numba import njit

from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import PluginError
from regpipe.hookspecs import hookimpl
from regpipe.kit import Matches, Pairing, index_name, nearest
from regpipe.kit.reduction import local_array, reduce_pairs, sum_pairs, upper_to_symmetric
from regpipe.kit.robust import kernel_weight
from regpipe.kit.surface import Normals, PlaneMatches, SurfaceICP
from regpipe.protocols import BuiltIndex


@njit(inline="always")
def point_to_plane(acc, moved, i, target, j, data):
    """The point-to-plane factor (regpipe.kit.reduction): one pair's weighted Gauss-Newton terms.

    ``data`` = (target normals, which exist, centre, kernel number, kernel
    scale).  The residual is the pair's distance along the target normal;
    its robust weight w (regpipe.kit.robust) scales the pair's terms: the
    upper triangle of J^T w J (row-major 6 x 6, entries 0-35; J = [s x n, n]
    about ``centre``), -J^T w r (36-41), and the squared point-to-point
    distance (42).  A pair without a target normal, or with weight 0, is
    not kept.
    """
    normals, valid, centre, kernel, scale = data
    if not valid[j]:
        return False
    s0, s1, s2 = moved[i, 0] - centre[0], moved[i, 1] - centre[1], moved[i, 2] - centre[2]
    d0, d1, d2 = s0 - (target[j, 0] - centre[0]), s1 - (target[j, 1] - centre[1]), s2 - (target[j, 2] - centre[2])
    n0, n1, n2 = normals[j, 0], normals[j, 1], normals[j, 2]
    r = d0 * n0 + d1 * n1 + d2 * n2
    w = kernel_weight(kernel, r, scale)
    if w <= 0.0:
        return False
    jac = local_array(6, np.float64)
    jac[0], jac[1], jac[2] = s1 * n2 - s2 * n1, s2 * n0 - s0 * n2, s0 * n1 - s1 * n0
    jac[3], jac[4], jac[5] = n0, n1, n2
    for a in range(6):
        wa = w * jac[a]
        for b in range(a, 6):
            acc[a * 6 + b] += wa * jac[b]
        acc[36 + a] -= wa * r
    acc[42] += d0 * d0 + d1 * d1 + d2 * d2
    return True


@njit(nogil=True, cache=True)
def _plane_chunks(moved, target, normals, valid, rows, centre, kernel, scale, partial, counts, first, last):
    reduce_pairs(point_to_plane, 43, moved, target, rows, (normals, valid, centre, kernel, scale), partial, counts,
                 first, last)


def _plane_system(moved, target, normals, valid, rows, centre, kernel, scale):
    """One pass over the pairs: the weighted 6 x 6 normal equations, pair count and squared point distances.

    Returns (a 6 x 6, b 6, kept pairs, sum of squared point-to-point
    distances of the kept pairs, rows outside [-1, len(target))): the sums
    of :func:`point_to_plane`, the matrix mirrored from its upper triangle.
    """
    total, kept, broken = sum_pairs(_plane_chunks, 43, len(rows), moved, target, normals, valid, rows, centre,
                                    kernel, scale)
    return upper_to_symmetric(total, 6), total[36:42].copy(), kept, float(total[42]), broken


@attrs.frozen(kw_only=True)
class PointToPlaneICP(SurfaceICP):
    """Point-to-plane ICP: nearest-neighbour pairs, residuals along target normals, a Gauss-Newton step each iteration.

    Stops as ``icp`` does (regpipe.kit.ICPLoop), and with
    ``degenerate-correspondences`` when the pairs leave a motion free (all on
    one plane, a sphere or a cylinder).
    """

    def prepare(self, source: PointCloud, target: PointCloud, index: BuiltIndex) -> Normals:
        return self.target_normals(target, index, on_demand=True)  # only the paired targets' are ever computed

    def match(self, pairing: Pairing) -> Matches:
        moved, target, index = pairing.moved, pairing.target, pairing.index
        _, rows = nearest(index, moved, pairing.bound, pairing.hint)
        prepared = pairing.prepared.cover(rows)
        centre = moved[0] if len(moved) else np.zeros(3)
        system, rhs, count, squared, bad = _plane_system(
            moved, target, prepared.vectors, prepared.valid, rows, centre, *self._kernel(pairing.bound))
        if bad:
            raise PluginError(f"index {index_name(index)} returned rows outside [-1, {len(target)})")
        rmse = float(np.sqrt(squared / count)) if count else 0.0
        return PlaneMatches(rows, int(count), rmse, system=system, rhs=rhs, centre=centre)


@hookimpl
def regpipe_components():
    return [Component("registrar", "icp-plane", PointToPlaneICP, aliases=("icp-point-to-plane",))]
