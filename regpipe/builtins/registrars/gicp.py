"""Generalized ICP, plane-to-plane (Segal, Haehnel & Thrun 2009), on regpipe.kit's ICP loop.

Each point carries the covariance of a plane through it: spread 1 along the
surface, ``epsilon`` across it (regpipe.kit.normals), so it is fixed by the
point's normal.  A pair's residual is weighed by the inverse of the two
covariances combined (the source's turned by the current estimate), and a
Gauss-Newton step on the linearised rotation minimises the sum.  Target
normals come from the target cloud or PCA over the pipeline's index; source
normals from the source cloud or PCA over a k-d tree of the source
(warm-kdtree's, :func:`own_normals`), both inside the registration's time (``normal_neighbours`` nearest points,
within ``normal_radius`` if set).  Each iteration's normal equations are
regpipe.kit.reduction's pair walk with this module's factor,
:func:`plane_to_plane`.
"""

from __future__ import annotations

import attrs
import numpy as np
from numba import njit

from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import PluginError
from regpipe.builtins.indexes.warm_kdtree import built_tree
from regpipe.hookspecs import hookimpl
from regpipe.kit import Matches, Pairing, index_name, nearest
from regpipe.kit.icp import subset_like
from regpipe.kit.reduction import local_array, reduce_pairs, sum_pairs, upper_to_symmetric
from regpipe.kit.robust import kernel_weight
from regpipe.kit.surface import Normals, PlaneMatches, SurfaceICP, target_normals
from regpipe.kit.validators import open_unit_interval
from regpipe.protocols import BuiltIndex


@attrs.frozen
class BothNormals:
    source: Normals
    target: Normals


@njit(inline="always")
def plane_to_plane(acc, moved, i, target, j, data):
    """The plane-to-plane (GICP) factor (regpipe.kit.reduction): one pair's weighted Gauss-Newton terms.

    ``data`` = (source normals, which exist, target normals, which exist,
    the current rotation, centre, epsilon, kernel number, kernel scale).
    The combined covariance of a pair is C_t + R C_s R^T with
    C = epsilon n n^T + (I - n n^T); its inverse weighs the residual
    e = t - p.  Adds, in the layout of icp_plane.point_to_plane, the upper
    triangle of J^T w C^-1 J (0-35), -J^T w C^-1 e (36-41) and |e|^2 (42),
    w the robust weight of |e|; then (43-78) the upper triangle of the
    point-to-plane normal equations of the same pair: what the surfaces
    themselves pin down, to tell degenerate shapes (a plane, whose in-surface
    motion only the covariances' tangential spread would hold).  A pair
    missing a normal, or with weight 0, is not kept.
    """
    source_normals, source_valid, target_normals, target_valid, rotation, centre, epsilon, kernel, scale = data
    if not (source_valid[i] and target_valid[j]):
        return False
    p0, p1, p2 = moved[i, 0] - centre[0], moved[i, 1] - centre[1], moved[i, 2] - centre[2]
    e0, e1, e2 = target[j, 0] - centre[0] - p0, target[j, 1] - centre[1] - p1, target[j, 2] - centre[2] - p2
    w = kernel_weight(kernel, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2), scale)
    if w <= 0.0:
        return False
    cov = local_array(9, np.float64)  # 3 x 3, row-major, as are info, jac (3 x 6) and mj
    info = local_array(9, np.float64)
    jac = local_array(18, np.float64)
    mj = local_array(18, np.float64)
    plane = local_array(6, np.float64)
    # the source normal turned by the estimate
    a0 = rotation[0, 0] * source_normals[i, 0] + rotation[0, 1] * source_normals[i, 1] + rotation[0, 2] * source_normals[i, 2]
    a1 = rotation[1, 0] * source_normals[i, 0] + rotation[1, 1] * source_normals[i, 1] + rotation[1, 2] * source_normals[i, 2]
    a2 = rotation[2, 0] * source_normals[i, 0] + rotation[2, 1] * source_normals[i, 1] + rotation[2, 2] * source_normals[i, 2]
    b0, b1, b2 = target_normals[j, 0], target_normals[j, 1], target_normals[j, 2]
    k = epsilon - 1.0
    cov[0] = 2.0 + k * (a0 * a0 + b0 * b0)
    cov[4] = 2.0 + k * (a1 * a1 + b1 * b1)
    cov[8] = 2.0 + k * (a2 * a2 + b2 * b2)
    cov[1] = cov[3] = k * (a0 * a1 + b0 * b1)
    cov[2] = cov[6] = k * (a0 * a2 + b0 * b2)
    cov[5] = cov[7] = k * (a1 * a2 + b1 * b2)
    # symmetric 3 x 3 inverse by cofactors (cov is positive definite: eigenvalues >= 2 epsilon)
    c00 = cov[4] * cov[8] - cov[5] * cov[7]
    c01 = cov[2] * cov[7] - cov[1] * cov[8]
    c02 = cov[1] * cov[5] - cov[2] * cov[4]
    det = cov[0] * c00 + cov[3] * c01 + cov[6] * c02
    info[0], info[1], info[2] = c00 / det, c01 / det, c02 / det
    info[4] = (cov[0] * cov[8] - cov[2] * cov[6]) / det
    info[5] = (cov[2] * cov[3] - cov[0] * cov[5]) / det
    info[8] = (cov[0] * cov[4] - cov[1] * cov[3]) / det
    info[3], info[6], info[7] = info[1], info[2], info[5]
    # residual e = d - p(delta), d e / d(omega, tau) = [[p]x, -I]
    for t in range(18):
        jac[t] = 0.0
    jac[1], jac[2] = -p2, p1
    jac[6], jac[8] = p2, -p0
    jac[12], jac[13] = -p1, p0
    jac[3] = jac[10] = jac[17] = -1.0
    for r in range(3):
        for col in range(6):
            mj[r * 6 + col] = info[r * 3] * jac[col] + info[r * 3 + 1] * jac[6 + col] + info[r * 3 + 2] * jac[12 + col]
    for a in range(6):
        for b in range(a, 6):
            acc[a * 6 + b] += w * (jac[a] * mj[b] + jac[6 + a] * mj[6 + b] + jac[12 + a] * mj[12 + b])
        acc[36 + a] -= w * (mj[a] * e0 + mj[6 + a] * e1 + mj[12 + a] * e2)
    acc[42] += e0 * e0 + e1 * e1 + e2 * e2
    plane[0], plane[1], plane[2] = p1 * b2 - p2 * b1, p2 * b0 - p0 * b2, p0 * b1 - p1 * b0
    plane[3], plane[4], plane[5] = b0, b1, b2
    for a in range(6):
        for b in range(a, 6):
            acc[43 + a * 6 + b] += plane[a] * plane[b]
    return True


@njit(nogil=True, cache=True)
def _gicp_chunks(moved, target, source_normals, source_valid, target_normals, target_valid, rows, rotation, centre,
                 epsilon, kernel, scale, partial, counts, first, last):
    reduce_pairs(plane_to_plane, 79, moved, target, rows,
                 (source_normals, source_valid, target_normals, target_valid, rotation, centre, epsilon, kernel, scale),
                 partial, counts, first, last)


def _gicp_system(moved, target, source_normals, source_valid, target_normals, target_valid, rows, rotation,
                 centre, epsilon, kernel, scale):
    """One pass over the pairs: the 6 x 6 normal equations of the plane-to-plane cost, count, squared distances.

    The sums of :func:`plane_to_plane`, returned as (a 6 x 6, b 6, kept
    pairs, squared distances, the point-to-plane 6 x 6 of the same pairs,
    rows outside [-1, len(target))), both matrices mirrored from their upper
    triangles.
    """
    total, kept, broken = sum_pairs(_gicp_chunks, 79, len(rows), moved, target, source_normals, source_valid,
                                    target_normals, target_valid, rows, rotation, centre, epsilon, kernel, scale)
    return (upper_to_symmetric(total, 6), total[36:42].copy(), kept, float(total[42]),
            upper_to_symmetric(total[43:], 6), broken)


@attrs.frozen(kw_only=True)
class GeneralizedICP(SurfaceICP):
    """Generalized ICP (plane-to-plane): pairs weighed by their points' plane covariances, Gauss-Newton steps.

    Stops as ``icp`` does (regpipe.kit.ICPLoop), and with
    ``degenerate-correspondences`` when the pairs leave a motion free.
    """

    epsilon: float = attrs.field(
        default=1e-3, validator=open_unit_interval,
        metadata={"doc": "a plane covariance's spread across the surface, relative to along it"},
    )

    def prepare(self, source: PointCloud, target: PointCloud, index: BuiltIndex) -> BothNormals:
        return BothNormals(own_normals(source, *self._neighbourhood()),  # every source point is paired
                           self.target_normals(target, index, on_demand=True))  # only the paired targets

    def prepared_for(self, prepared: BothNormals, rows: slice) -> BothNormals:
        source = prepared.source
        return BothNormals(Normals(subset_like(source.vectors, source.vectors[rows]),
                                   subset_like(source.valid, source.valid[rows])), prepared.target)

    def match(self, pairing: Pairing) -> Matches:
        moved, target, index, normals = pairing.moved, pairing.target, pairing.index, pairing.prepared
        _, rows = nearest(index, moved, pairing.bound, pairing.hint)
        normals.target.cover(rows)
        centre = moved[0] if len(moved) else np.zeros(3)
        system, rhs, count, squared, constraints, bad = _gicp_system(
            moved, target, normals.source.vectors, normals.source.valid, normals.target.vectors,
            normals.target.valid, rows, np.ascontiguousarray(pairing.rotation), centre, self.epsilon,
            *self._kernel(pairing.bound))
        if bad:
            raise PluginError(f"index {index_name(index)} returned rows outside [-1, {len(target)})")
        rmse = float(np.sqrt(squared / count)) if count else 0.0
        return PlaneMatches(rows, int(count), rmse, system=system, rhs=rhs, centre=centre, constraints=constraints)


def own_normals(cloud: PointCloud, neighbours: int, radius: float | None = None, min_neighbours: int = 0) -> Normals:
    """A cloud's own normals, or PCA normals over a k-d tree of its points (the source has no index of its own):
    warm-kdtree's where its kernels are built (its searches cost half scipy's, neighbourhoods in one), else
    scipy's."""
    tree = None if cloud.normals is not None else built_tree(cloud.points)
    return target_normals(cloud, tree, neighbours, radius, min_neighbours)


@hookimpl
def regpipe_components():
    return [Component("registrar", "gicp", GeneralizedICP, aliases=("icp-plane-to-plane",))]
