"""What the surface-aware ICP variants share: a robust kernel, normals, and a Gauss-Newton step.

``icp-plane`` and ``gicp`` (regpipe/builtins/registrars/) are ``SurfaceICP``
subclasses: each keeps its own per-pair cost and sums its 6 x 6 normal
equations into a :class:`PlaneMatches`; ``update`` solves them.  Normals come
from the cloud when it has them, else from PCA over any index's ``query_knn``
(:func:`target_normals`).  A plugin's surface variant builds on the same base.
"""

from __future__ import annotations

import math
from typing import Literal

import attrs
import numpy as np

from regpipe.cloud import PointCloud
from regpipe.errors import InputError
from regpipe.kit.alignment import solve_linearised
from regpipe.kit.icp import WIDE_POINTS, ICPLoop, Matches, min_motion_bound_field, wide_points_field
from regpipe.kit.index_checks import index_name
from regpipe.kit.normals import pca_normals
from regpipe.kit.robust import KERNEL_IDS, KERNELS
from regpipe.kit.scale import DataScale
from regpipe.kit.validators import at_least_one, positive, positive_or_infinite
from regpipe.protocols import BuiltIndex

__all__ = ["ON_DEMAND_NORMALS", "Kernel", "Normals", "PlaneMatches", "SurfaceICP", "target_normals"]

Kernel = Literal["none", "huber", "cauchy", "geman-mcclure", "tukey"]


#: The surface variants' ``min_motion_bound``: a Gauss-Newton step on planes converges in a few iterations, then
#: creeps (or flips between two sets of pairs) by a thousandth of a point spacing or less per iteration for as many
#: again.  Measured on the real pairs of benchmarks/defaults_real.py (docs/registrars.md, "Stopping"): a median
#: 11% fewer iterations and no error moved by more than 0.014 degrees; at 0.003 (1% of a spacing) 15% fewer, but
#: PCL's voxelised 400-point bunny stopped 0.55 degrees short.  0.1% of the data's bound (3 spacings) is 0.3% of a
#: spacing.
SURFACE_MIN_MOTION_BOUND = 0.001
#: Targets from this many points get their estimated normals on demand (Normals.cover) in the built-in variants:
#: a partial overlap pairs a third to two thirds of a target (3DMatch's fragments: 35%), and each of the others'
#: normals costs a k-NN search and a PCA for nothing.  Smaller ones get all at once: each on-demand batch costs
#: ~0.1 ms of calls whatever its size, more than the normals it skips on a few thousand points.
ON_DEMAND_NORMALS = 50_000


@attrs.frozen
class PlaneMatches(Matches):
    """Matches summarised by their point-to-plane normal equations (see _plane_system)."""

    system: np.ndarray = None  # 6 x 6
    rhs: np.ndarray = None  # 6
    centre: np.ndarray = None
    constraints: np.ndarray | None = None  # what decides degeneracy, when not ``system`` itself (gicp)


@attrs.frozen
class Normals:
    """A target's unit normals and which of them exist (points with too few neighbours have none).

    Normals found on demand (``target_normals(..., on_demand=True)``) are computed only for the target rows
    :meth:`cover` is given: on a partial overlap most of a target is never paired, and its normals would be
    computed for nothing.  Until then a row reads as having none.
    """

    vectors: np.ndarray
    valid: np.ndarray
    pending: _Pending | None = attrs.field(default=None, repr=False, eq=False)  # None: every normal is computed

    def cover(self, rows: np.ndarray) -> Normals:
        """These normals with those of target ``rows`` (-1s ignored) computed; itself (filled in place)."""
        if self.pending is not None:
            self.pending.fill(self, rows)
        return self


@attrs.frozen(eq=False)
class _Pending:
    """How on-demand normals are found (target_normals' search and neighbourhood), and which already are."""

    points: np.ndarray
    index: BuiltIndex
    neighbours: int
    radius: float | None
    min_neighbours: int
    computed: np.ndarray  # per target row

    def fill(self, normals: Normals, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.int64).ravel()
        rows = rows[(rows >= 0) & (rows < len(self.points))]  # rows outside: the pass's own check names the index
        rows = rows[~self.computed[rows]]
        if not len(rows):
            return
        wanted = np.zeros(len(self.points), dtype=np.bool_)  # each row once, in order
        wanted[rows] = True
        rows = np.flatnonzero(wanted)
        neighbourhoods = _neighbourhoods(self.points, self.points[rows], self.index, self.neighbours, self.radius,
                                         self.min_neighbours)
        normals.vectors[rows], normals.valid[rows] = pca_normals(self.points, neighbourhoods)
        self.computed[rows] = True


@attrs.frozen(kw_only=True)
class SurfaceICP(ICPLoop):
    """What icp-plane and gicp share: a robust kernel, normals from neighbours, and a Gauss-Newton step.

    Their ``match`` sums the 6 x 6 normal equations of the pairs in one pass (a ``PlaneMatches``);
    ``update`` solves them.
    """

    wide_points: int = wide_points_field(WIDE_POINTS)
    min_motion_bound: float = min_motion_bound_field(SURFACE_MIN_MOTION_BOUND)
    kernel: Kernel = attrs.field(
        default="none", validator=attrs.validators.in_(KERNELS),
        metadata={"doc": "robust kernel on each pair's residual (icp-plane: along the normal; gicp: the pair "
                         "distance): " + ", ".join(KERNELS)},
    )
    kernel_scale: float | None = attrs.field(
        default=None, validator=positive,
        metadata={"doc": "residual where the kernel starts to down-weight, target units (None: a third of each "
                         "iteration's correspondence bound, as KISS-ICP ties its kernel to its threshold)"},
    )
    normal_neighbours: int = attrs.field(
        default=20, validator=at_least_one,
        metadata={"doc": "most neighbours for each normal (PCA), for clouds without normals of their own"},
    )
    normal_radius: float | None = attrs.field(
        default=None, validator=positive_or_infinite,
        metadata={"infinite": True, "doc": "neighbours beyond this count for a normal only to reach normal_min_neighbours (None: "
                         "normal_spacings x the point spacing; inf: the nearest normal_neighbours, however far)"},
    )
    normal_spacings: float = attrs.field(
        default=2.5, validator=positive,
        metadata={"doc": "normal_radius in point spacings, when it is None"},
    )
    normal_min_neighbours: int = attrs.field(
        default=10, validator=at_least_one,
        metadata={"doc": "fewest neighbours for a normal, however far (a sparse cloud still gets planar patches)"},
    )

    def scaled(self, scale: DataScale) -> SurfaceICP:
        """As ICPLoop.scaled, and the normals' radius from the point spacing when unset."""
        out = super().scaled(scale)
        if self.normal_radius is None:
            out = attrs.evolve(out, normal_radius=scale.length(self.normal_spacings))
        return out

    def unscaled(self) -> bool:
        return super().unscaled() or self.normal_radius is None

    def target_normals(self, target: PointCloud, index: BuiltIndex, *, on_demand: bool = False) -> Normals:
        """The target's normals as this registrar's parameters find them: the cloud's own, else PCA over its
        neighbours in ``index`` (normal_neighbours, normal_radius, normal_min_neighbours).  A variant's ``prepare``
        returns them.  ``on_demand`` (for targets of ON_DEMAND_NORMALS points or more; smaller ones get all at
        once): its ``match`` calls their ``cover(rows)`` on each iteration's pairs before reading them."""
        on_demand = on_demand and len(target) >= ON_DEMAND_NORMALS
        return target_normals(target, index, *self._neighbourhood(), on_demand=on_demand)

    def _neighbourhood(self) -> tuple[int, float | None, int]:
        """(most neighbours, radius or None, fewest neighbours), as target_normals takes them."""
        radius = None if self.normal_radius is None or math.isinf(self.normal_radius) else float(self.normal_radius)
        return self.normal_neighbours, radius, self.normal_min_neighbours

    def _kernel(self, bound: float | None) -> tuple[int, float]:
        """The kernel's number and scale for an iteration with this correspondence bound, as the passes take them."""
        if self.kernel_scale is not None:
            scale = float(self.kernel_scale)
        else:
            scale = bound / 3.0 if bound is not None and math.isfinite(bound) else 1.0
        return KERNEL_IDS[self.kernel], scale

    def update(self, matches: PlaneMatches) -> tuple[np.ndarray, np.ndarray]:
        return solve_linearised(matches.system, matches.rhs, matches.centre, matches.constraints)


def target_normals(target: PointCloud, index: BuiltIndex, neighbours: int, radius: float | None = None,
                   min_neighbours: int = 0, *, on_demand: bool = False) -> Normals:
    """The target's own normals (made unit length), or PCA normals over its ``neighbours`` nearest points.

    With ``radius``, only neighbours within it count (Open3D's hybrid search), except that the nearest
    ``min_neighbours`` always do; a point with fewer than 3 has no normal, and its pairs are dropped.
    ``on_demand``: estimated ones are computed as :meth:`Normals.cover` asks for them (the same normals).
    """
    if target.normals is not None:
        lengths = np.linalg.norm(target.normals, axis=1)
        valid = lengths > 0
        vectors = np.divide(target.normals, lengths[:, None], out=np.zeros_like(target.normals),
                            where=valid[:, None])
        return Normals(vectors, valid)
    if getattr(index, "query_knn", None) is None:
        raise InputError(f"the target has no normals and index {index_name(index)} has no query_knn "
                         "to estimate them; use an index that has (kdtree, warm-kdtree, brute, delaunay)")
    points = target.points
    if on_demand:
        pending = _Pending(points, index, neighbours, radius, min_neighbours, np.zeros(len(points), np.bool_))
        return Normals(np.zeros((len(points), 3)), np.zeros(len(points), np.bool_), pending)
    vectors, valid = pca_normals(points, _neighbourhoods(points, points, index, neighbours, radius, min_neighbours))
    return Normals(vectors, valid)


def _neighbourhoods(points: np.ndarray, queries: np.ndarray, index: BuiltIndex, neighbours: int,
                    radius: float | None, min_neighbours: int) -> np.ndarray:
    """Each query's neighbourhood among ``points`` as target_normals defines it: rows, nearest first, -1s last.

    An index with ``query_neighbourhoods(points, k, radius, least)`` (warm-kdtree) finds them in one search;
    any other in a search bounded by the radius and a second one for the rows it leaves short.
    """
    k = min(neighbours, len(points))
    least = min(min_neighbours, k)
    one_search = getattr(index, "query_neighbourhoods", None)
    if radius is not None and least > 0 and one_search is not None:
        return one_search(queries, k, radius, least)[1]
    _, rows = index.query_knn(queries, k, radius)
    if radius is not None and least > 0:
        # A search bounded by the radius prunes from its first leaf (a third to a half of an unbounded one's
        # cost); points with fewer than ``least`` neighbours within it then take their nearest ``least``, however
        # far: the same neighbourhoods as the nearest k with those past the radius dropped.
        short = np.flatnonzero(np.asarray(rows)[:, least - 1] < 0)  # rows are nearest first, -1s last
        if len(short):
            rows = np.array(rows, dtype=np.int64)
            _, nearest_rows = index.query_knn(queries[short], least)
            rows[short] = -1
            rows[short, :least] = nearest_rows
    return rows
