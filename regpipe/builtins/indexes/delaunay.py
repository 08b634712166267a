"""The delaunay index: exact nearest neighbours by greedy walks on a Delaunay triangulation.

A site is the nearest site of a query exactly when none of its Delaunay
neighbours is closer (its Voronoi cell is bounded by the bisectors with those
neighbours alone).  So walking from any start vertex to a closer neighbour
until there is none ends at the exact nearest neighbour, for queries inside
or outside the convex hull.  A good start makes the walk short: the hint (last
iteration's answer, inside ICP), else the nearest of a few hundred vertices
spread over the cloud.

The triangulation is scipy's Qhull, on the distinct points, centred and scaled,
in the frame of their principal axes.  Points flat to within
``flat_tolerance`` of the extent in some axis are triangulated in fewer
dimensions (a plane, a line): for such points the nearest neighbour in space is
the nearest neighbour of the query's projection.  Duplicates map to one vertex;
the rare points Qhull leaves out for precision are checked against every query
directly, so the answer stays exact.

The k nearest neighbours (``query_knn``) grow from the nearest one: the sites
within any ball about the query induce a connected subgraph of the Delaunay
graph, so taking sites best first from a priority queue of the neighbours of
those already taken yields them in order of distance.  On a flat cloud the
queue is ordered by distance in the plane and stops once the plane distance,
with the least the off-plane distance can add, passes the k-th best in space.
"""

from __future__ import annotations

import math

import attrs
import numpy as np
from numba import njit, prange

from regpipe.kit.index_checks import check_hint, check_k, check_max_distance, check_points, check_target, mark_misses
from regpipe.kit.knn import offer
from regpipe.kit.validators import non_negative
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.kit.warmup import exercise_index

#: Relative thickness below which Qhull's triangulation can no longer be trusted to be Delaunay.
_THINNEST = 1e-11
#: A larger tolerance would project clouds that are not flat, and the answers would no longer be exact.
MAX_FLAT_TOLERANCE = 1e-3
#: Vertices, spread at random, tried as starts for queries without a hint.
_SEEDS = 256


@njit(cache=True)
def _squared(queries, j, sites, u):
    dx, dy, dz = queries[j, 0] - sites[u, 0], queries[j, 1] - sites[u, 1], queries[j, 2] - sites[u, 2]
    return dx * dx + dy * dy + dz * dz


@njit(parallel=True, cache=True)
def _walk(sites, indptr, neighbours, seeds, left_out, site_plane, query_plane, query_off, stray, queries, start,
          nearest, distances):
    """Greedy walk per query from ``start`` (-1: the nearest seed), then the left-out sites.

    For a cloud triangulated in fewer dimensions (a plane or a line),
    ``site_plane`` and ``query_plane`` hold the in-plane coordinates of sites
    and queries, ``query_off`` each query's distance from the plane and
    ``stray`` the largest distance of a site from it; otherwise they are
    empty.  The walk then ends near the nearest site in space, and the sites
    that could still be nearer lie in a small disc around it, searched exactly.
    """
    for j in prange(queries.shape[0]):
        v = start[j]
        if v < 0:
            best2 = np.inf
            for s in seeds:
                d2 = _squared(queries, j, sites, s)
                if d2 < best2:
                    best2, v = d2, s
        d_v = _squared(queries, j, sites, v)
        while True:
            step, d_step = v, d_v
            for k in range(indptr[v], indptr[v + 1]):
                d2 = _squared(queries, j, sites, neighbours[k])
                if d2 < d_step:
                    step, d_step = neighbours[k], d2
            if step == v:
                break
            v, d_v = step, d_step
        if site_plane.shape[0]:
            # A site p beats v only if |q_plane - p_plane|^2 < d_v - (off - stray)^2; those sites form a
            # connected piece of the Delaunay graph around v (each walks down to v inside the disc).
            gap = max(query_off[j] - stray, 0.0)
            frontier = [v]
            seen = {v}
            while frontier:
                w = frontier.pop()
                for k in range(indptr[w], indptr[w + 1]):
                    u = neighbours[k]
                    if u in seen:
                        continue
                    planar = 0.0
                    for c in range(site_plane.shape[1]):
                        planar += (query_plane[j, c] - site_plane[u, c]) ** 2
                    if planar <= (d_v - gap * gap) * (1.0 + 1e-12):
                        seen.add(u)
                        frontier.append(u)
                        d2 = _squared(queries, j, sites, u)
                        if d2 < d_v:
                            v, d_v = u, d2
        for u in left_out:
            d2 = _squared(queries, j, sites, u)
            if d2 < d_v:
                v, d_v = u, d2
        nearest[j] = v
        distances[j] = math.sqrt(d_v)


@njit(inline="always")
def _key(queries, j, sites, site_plane, query_plane, u):
    """What the k-NN queue is ordered by: squared distance in space, or in the plane for a flat cloud."""
    if site_plane.shape[0] == 0:
        return _squared(queries, j, sites, u)
    planar = 0.0
    for c in range(site_plane.shape[1]):
        planar += (query_plane[j, c] - site_plane[u, c]) ** 2
    return planar


@njit(inline="always")
def _offer_site(best, found, k, d2, u, row_indptr, site_rows, worst, bound2):
    """Offer each target row of site u (its duplicates) at squared distance d2; the new pruning radius."""
    for r in range(row_indptr[u], row_indptr[u + 1]):
        if not d2 < worst:
            break
        offer(best, found, d2, site_rows[r])
        worst = min(best[k - 1], bound2)
    return worst


@njit(parallel=True, cache=True)
def _knn(sites, indptr, neighbours, seeds, left_out, row_indptr, site_rows, site_plane, query_plane, query_off, stray,
         queries, start, bound2, distances, rows):
    """The k = distances.shape[1] nearest target rows of each query within ``bound2`` (squared), nearest first.

    Per query: a greedy walk by the queue's key (see _key) from ``start``
    (-1: the nearest seed) to the vertex nearest by that key, then best-first
    expansion over the Delaunay graph, offering each site's rows to a sorted
    buffer of k (the query's rows of ``distances``, squared until the end, and
    ``rows``), until the queue's next key, plus the least squared distance off
    the plane (flat clouds), exceeds the k-th best distance (or the bound).
    The sites Qhull left out are then offered directly.
    """
    m, k = distances.shape
    n_sites = sites.shape[0]
    flat = site_plane.shape[0] > 0
    chunks = max(1, min(m // 64, 64))
    for c in prange(chunks):
        taken = np.full(n_sites, -1, np.int64)  # the last query that put each site on its queue
        heap_key = np.empty(n_sites)  # the queue: each site enters at most once per query
        heap_site = np.empty(n_sites, np.int64)
        for j in range(c * m // chunks, (c + 1) * m // chunks):
            best = distances[j]
            found = rows[j]
            for t in range(k):
                best[t] = np.inf
                found[t] = -1
            v = start[j]
            if v < 0:
                d_v = np.inf
                for s in seeds:
                    d2 = _key(queries, j, sites, site_plane, query_plane, s)
                    if d2 < d_v:
                        d_v, v = d2, s
            d_v = _key(queries, j, sites, site_plane, query_plane, v)
            while True:
                step, d_step = v, d_v
                for e in range(indptr[v], indptr[v + 1]):
                    d2 = _key(queries, j, sites, site_plane, query_plane, neighbours[e])
                    if d2 < d_step:
                        step, d_step = neighbours[e], d2
                if step == v:
                    break
                v, d_v = step, d_step
            gap = max(query_off[j] - stray, 0.0) if flat else 0.0
            gap2 = gap * gap
            worst = bound2
            taken[v] = j
            heap_key[0] = d_v
            heap_site[0] = v
            size = 1
            while size > 0:
                key_u, u = heap_key[0], heap_site[0]  # pop the least key
                size -= 1
                last_key, last_site = heap_key[size], heap_site[size]
                i = 0
                while True:
                    child = 2 * i + 1
                    if child >= size:
                        break
                    if child + 1 < size and heap_key[child + 1] < heap_key[child]:
                        child += 1
                    if heap_key[child] >= last_key:
                        break
                    heap_key[i], heap_site[i] = heap_key[child], heap_site[child]
                    i = child
                heap_key[i], heap_site[i] = last_key, last_site
                if flat:
                    if (key_u + gap2) * (1.0 - 1e-9) > worst:
                        break
                    d2 = _squared(queries, j, sites, u)
                else:
                    if key_u > worst:
                        break
                    d2 = key_u
                worst = _offer_site(best, found, k, d2, u, row_indptr, site_rows, worst, bound2)
                for e in range(indptr[u], indptr[u + 1]):
                    w = neighbours[e]
                    if taken[w] == j:
                        continue
                    taken[w] = j
                    key_w = _key(queries, j, sites, site_plane, query_plane, w)
                    if (key_w + gap2) * (1.0 - 1e-9) > worst:
                        continue  # beyond the k-th best already, and that only shrinks
                    i = size  # push: sift up
                    size += 1
                    while i > 0:
                        parent = (i - 1) >> 1
                        if heap_key[parent] <= key_w:
                            break
                        heap_key[i], heap_site[i] = heap_key[parent], heap_site[parent]
                        i = parent
                    heap_key[i], heap_site[i] = key_w, w
            for u in left_out:
                d2 = _squared(queries, j, sites, u)
                if d2 < worst:
                    worst = _offer_site(best, found, k, d2, u, row_indptr, site_rows, worst, bound2)
            for t in range(k):
                best[t] = math.sqrt(best[t])


@attrs.frozen(eq=False)
class _Triangulation:
    sites: np.ndarray  # distinct target points, original coordinates
    rows: np.ndarray  # a target row of each site
    row_indptr: np.ndarray  # every target row of site i (duplicates): site_rows[row_indptr[i]:row_indptr[i + 1]]
    site_rows: np.ndarray
    start_of_row: np.ndarray  # the vertex to start from for each target row (hints)
    indptr: np.ndarray  # Delaunay neighbours of site i: neighbours[indptr[i]:indptr[i + 1]]
    neighbours: np.ndarray
    seeds: np.ndarray  # starts for queries without a hint
    left_out: np.ndarray  # sites Qhull did not use as vertices
    centre: np.ndarray
    frame: np.ndarray  # 3 x dims: the principal axes kept, divided by the extent
    plane: np.ndarray  # 3 x dims: the principal axes kept (fewer than 3 dimensions), else 3 x 0
    off_plane: np.ndarray  # 3 x (3 - dims): the axes dropped
    site_plane: np.ndarray  # sites in the plane's coordinates (fewer than 3 dimensions), else empty
    stray: float  # largest distance of a site from the plane
    line_order: np.ndarray | None  # 1 dimension: sites sorted along the line
    line_coordinate: np.ndarray | None

    @property
    def dimensions(self) -> int:
        return self.frame.shape[1]


def triangulate(points: np.ndarray, flat_tolerance: float) -> _Triangulation:
    sites, rows, site_of_row = np.unique(points, axis=0, return_index=True, return_inverse=True)
    site_of_row = site_of_row.reshape(-1)
    centre = sites.mean(axis=0)
    centred = sites - centre
    extent = float(np.abs(centred).max())
    axes = np.linalg.eigh(centred.T @ centred)[1][:, ::-1]  # principal axes, widest first
    thickness = np.abs(centred @ axes).max(axis=0) if len(sites) > 1 else np.zeros(3)
    kept = thickness > flat_tolerance * extent if extent > 0 else np.zeros(3, dtype=bool)
    dims = int(kept.sum())
    frame = axes[:, kept] / (extent if extent > 0 else 1.0)
    coords = centred @ frame
    plane = axes[:, kept] if 0 < dims < 3 else np.zeros((3, 0))
    off_plane = axes[:, ~kept]
    site_plane = np.ascontiguousarray(centred @ plane) if 0 < dims < 3 else np.zeros((0, 0))
    stray = float(np.linalg.norm(centred @ off_plane, axis=1).max()) if 0 < dims < 3 else 0.0
    empty = np.zeros(0, dtype=np.int64)
    line_order = line_coordinate = None
    left_out, seeds = empty, np.zeros(1, dtype=np.int64)
    if dims == 0:
        indptr, neighbours = np.zeros(len(sites) + 1, dtype=np.int64), empty
    elif dims == 1:
        line_order = np.argsort(coords[:, 0], kind="stable")
        line_coordinate = coords[line_order, 0]
        # on a line the Delaunay neighbours are the next sites either side
        indptr = np.zeros(len(sites) + 1, dtype=np.int64)
        degree = np.full(len(sites), 2)
        degree[line_order[[0, -1]]] = 1
        indptr[1:] = np.cumsum(degree)
        neighbours = np.empty(indptr[-1], dtype=np.int64)
        fill = indptr[:-1].copy()
        for a, b in ((line_order[:-1], line_order[1:]), (line_order[1:], line_order[:-1])):
            neighbours[fill[a]] = b
            fill[a] += 1
    else:
        from scipy.spatial import Delaunay, QhullError  # here, not at import: scipy.spatial takes 0.3-0.5 s

        try:
            delaunay = Delaunay(coords)
        except QhullError as exc:
            lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
            cause = next((line for line in lines if "error" in line), lines[0] if lines else "")
            raise InputError(
                f"delaunay build: Qhull could not triangulate the {len(sites)} distinct points ({cause}); "
                f"flat or nearly flat clouds are handled when flat_tolerance (now {flat_tolerance:g}) "
                "covers their thickness, or use the kdtree index"
            ) from None
        thinnest = float(thickness[kept].min())
        if thinnest < _THINNEST * extent:
            # Qhull succeeds on some such clouds but its triangulation is then no longer Delaunay.
            raise InputError(
                f"delaunay build: the cloud is {thinnest / extent:.3g} of its extent thick, too thin for an exact "
                f"{dims}-D triangulation; use flat_tolerance >= {_THINNEST:g} so it is triangulated as flat"
            )
        indptr, neighbours = (a.astype(np.int64) for a in delaunay.vertex_neighbor_vertices)
        # Qhull's point at infinity (option Qz, index len(sites)) may be listed too: not a site.
        coplanar = delaunay.coplanar[delaunay.coplanar[:, 0] < len(sites)].astype(np.int64)
        left_out = np.unique(coplanar[:, 0])
        vertices = np.setdiff1d(np.arange(len(sites)), left_out)
        seeds = np.random.default_rng(0).choice(vertices, size=min(len(vertices), _SEEDS), replace=False)
    start_of_site = np.arange(len(sites), dtype=np.int64)
    if len(left_out):  # a left-out site starts its walks at the vertex Qhull found nearest to it
        start_of_site[coplanar[:, 0]] = np.where(coplanar[:, 2] < len(sites), coplanar[:, 2], seeds[0])
    return _Triangulation(
        sites=sites,
        rows=rows.astype(np.int64),
        row_indptr=np.concatenate([[0], np.cumsum(np.bincount(site_of_row, minlength=len(sites)))]).astype(np.int64),
        site_rows=np.argsort(site_of_row, kind="stable").astype(np.int64),
        start_of_row=start_of_site[site_of_row],
        indptr=np.ascontiguousarray(indptr),
        neighbours=np.ascontiguousarray(neighbours),
        seeds=seeds.astype(np.int64),
        left_out=left_out,
        centre=centre,
        frame=frame,
        plane=plane,
        off_plane=off_plane,
        site_plane=site_plane,
        stray=stray,
        line_order=line_order,
        line_coordinate=line_coordinate,
    )


def _cold_starts(tri: _Triangulation, queries: np.ndarray) -> np.ndarray:
    """Start vertices for queries without hints: -1 asks the walk to start from the nearest seed.

    (Point location by ``Delaunay.find_simplex`` would give better starts, but its first call
    computes a transform for every simplex, which costs more than walking from a seed.)
    """
    if tri.dimensions == 0:
        return np.zeros(len(queries), dtype=np.int64)
    if tri.dimensions == 1:
        coordinate = (queries - tri.centre) @ tri.frame[:, 0]
        at = np.searchsorted(tri.line_coordinate, coordinate).clip(0, len(tri.line_order) - 1)
        return tri.line_order[at]
    return np.full(len(queries), -1, dtype=np.int64)


@attrs.frozen
class DelaunayIndex:
    """Exact 1-NN by greedy walks on scipy's Delaunay triangulation; uses hints as walk starts."""

    flat_tolerance: float = attrs.field(
        default=1e-10,
        validator=[non_negative, attrs.validators.le(MAX_FLAT_TOLERANCE)],
        metadata={"doc": f"thickness (x extent) below which a cloud is triangulated as flat (at most {MAX_FLAT_TOLERANCE:g})"},
    )

    def build(self, points: np.ndarray) -> BuiltDelaunay:
        points = check_target(points, "delaunay build")
        return BuiltDelaunay(self, len(points), triangulate(points, self.flat_tolerance))

    def warm_up(self) -> None:
        """Compile the build and query kernels (see regpipe.kit.warmup)."""
        exercise_index(self)


@attrs.frozen(eq=False)
class BuiltDelaunay:
    """A :class:`DelaunayIndex` built on one target: its triangulation, walked by each query."""

    index: DelaunayIndex
    targets: int  # number of target points (rows, duplicates included)
    triangulation: _Triangulation = attrs.field(repr=False)

    @property
    def dimensions(self) -> int:
        """Dimensions the target was triangulated in (3, or fewer for flat clouds)."""
        return self.triangulation.dimensions

    @property
    def left_out(self) -> int:
        """Distinct target points Qhull did not use as vertices (each query checks them directly)."""
        return len(self.triangulation.left_out)

    def query(self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None):
        """Exact 1-NN of each point; walks start at the hint's vertex, else at the nearest seed."""
        tri = self.triangulation
        queries = check_points(points, "delaunay query")
        bound = check_max_distance(max_distance)
        hint = check_hint(hint, len(queries), len(tri.start_of_row))
        if hint is None:
            start = _cold_starts(tri, queries)
        else:
            start = tri.start_of_row[hint]
            cold = hint < 0
            if cold.any():
                start[cold] = _cold_starts(tri, queries[cold])
        nearest = np.empty(len(queries), dtype=np.int64)
        distances = np.empty(len(queries))
        query_plane, query_off = np.zeros((0, 0)), np.zeros(0)
        if len(tri.site_plane):
            centred = queries - tri.centre
            query_plane = np.ascontiguousarray(centred @ tri.plane)
            query_off = np.linalg.norm(centred @ tri.off_plane, axis=1)
        _walk(tri.sites, tri.indptr, tri.neighbours, tri.seeds, tri.left_out, tri.site_plane, query_plane, query_off,
              tri.stray, queries, start, nearest, distances)
        indices = tri.rows[nearest]
        return mark_misses(distances, indices, bound)

    def query_knn(self, points: np.ndarray, k: int, max_distance: float | None = None):
        """Exact k nearest neighbours of each point: M x k distances (ascending) and rows, inf / -1 past the bound.

        Best-first expansion over the Delaunay graph from each query's nearest vertex (see _knn); duplicates
        are separate neighbours, at the same distance.
        """
        tri = self.triangulation
        queries = check_points(points, "delaunay query_knn")
        queries = queries if queries.flags.writeable else queries.copy()  # one array type: one compiled kernel
        k = check_k(k)
        bound = check_max_distance(max_distance)
        distances = np.empty((len(queries), k))
        rows = np.empty((len(queries), k), dtype=np.int64)
        if not len(queries):
            return distances, rows
        query_plane, query_off = np.zeros((0, 0)), np.zeros(0)
        if len(tri.site_plane):
            centred = queries - tri.centre
            query_plane = np.ascontiguousarray(centred @ tri.plane)
            query_off = np.linalg.norm(centred @ tri.off_plane, axis=1)
        _knn(tri.sites, tri.indptr, tri.neighbours, tri.seeds, tri.left_out, tri.row_indptr, tri.site_rows,
             tri.site_plane, query_plane, query_off, tri.stray, queries, _cold_starts(tri, queries),
             np.nextafter(bound * bound, np.inf), distances, rows)
        return mark_misses(distances, rows, bound)


@hookimpl
def regpipe_components():
    return [Component("index", "delaunay", DelaunayIndex)]
