"""Lloyd (centroidal Voronoi) resampling: n points spread evenly over the surface that a cloud samples.

The surface is represented by weighted density samples.  For a mesh they are a
quadrature of its triangles (the centroids of equal pieces of each triangle, and
the vertices, weighted by the areas they stand for).  For a cloud without faces they are its own points, each
weighted by the area it stands for (from its k-nearest-neighbour radius) and, when
there are too few of them per output point, spread evenly over a small ellipse
along the local surface.  Lloyd's iteration then alternates an exact nearest-site
assignment of the samples with a move of every site to the weighted centroid of
its cell, projected back onto the surface; empty cells are reseeded where coverage
is worst.

The assignment is the costly step.  Sites move little between iterations, so each
sample first looks only at the neighbours (in a k-nearest-site graph) of the site it
had before.  Two triangle-inequality bounds prove that answer exact for nearly every
sample; the few others are searched in a KD-tree.  The graph is rebuilt only when
the sites have drifted far enough to weaken the bounds.  Memory is O(samples + n).
"""

from __future__ import annotations

import math
from typing import Literal

import attrs
import numba
import numpy as np

from regpipe.kit.validators import (
    MAX_SAMPLE_POINTS, at_least_one, non_negative, point_count, positive, seed_value,
)
from regpipe.builtins.samplers import lloyd_kernels as kernels
from regpipe.builtins.samplers.surface import triangle_areas
from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.kit.warmup import tiny_cloud, tiny_mesh

GRAPH_NEIGHBOURS = 16  # sites in each site's candidate list, itself included
REBUILD_UNSURE = 0.02  # rebuild the graph once more than this fraction of the samples needed a full search
REBUILD_DRIFT = 0.5  # ... or once a site has drifted this fraction of the median graph radius
SERIAL_BELOW = 200_000  # density samples under which one thread beats waking others for every pass
PROJECTIONS = {"none": 0, "plane": 1, "snap": 2}


def _kdtree(points: np.ndarray):
    """scipy's cKDTree on ``points``, imported when first built (scipy.spatial takes 0.3-0.5 s to import)."""
    from scipy.spatial import cKDTree

    return cKDTree(points, balanced_tree=False, compact_nodes=False)


@attrs.frozen
class LloydReport:
    """What one Lloyd run did.

    ``energy[t]`` is the quantization energy right after the assignment of
    iteration t: the sum over the density samples of weight x squared distance to
    the nearest site, the weights summing to the surface's area.  ``max_move`` is
    the largest move of a site in the last iteration (reseeded sites not counted),
    ``max_move_rel`` the same in units of ``spacing``, the mean spacing
    sqrt(area / n) that ``tol`` is measured in.
    """

    energy: tuple[float, ...]
    iterations: int
    converged: bool
    max_move: float
    max_move_rel: float
    spacing: float
    reseeded: int  # empty cells moved to where coverage was worst, over all iterations
    samples: int  # density samples the sites were fitted to
    full_searches: int  # sample assignments the graph bounds could not settle, over all iterations


def _one_of(*values):
    return attrs.validators.in_(values)


@attrs.frozen
class LloydSampler:
    """n points spread evenly over the surface by Lloyd's centroidal Voronoi iteration (n may exceed the input)."""

    n: int | None = attrs.field(default=None, validator=point_count, metadata={"doc": "points to produce"})
    ratio: float | None = attrs.field(
        default=None, validator=positive, metadata={"doc": "points to produce, as a multiple of the input's count"}
    )
    iterations: int = attrs.field(default=30, validator=at_least_one, metadata={"doc": "most Lloyd iterations"})
    tol: float = attrs.field(
        default=0.01, validator=non_negative,
        metadata={"doc": "converged when no site moves more than tol x the mean spacing"},
    )
    weighting: Literal["area", "points"] = attrs.field(
        default="area", validator=_one_of("area", "points"),
        metadata={"doc": "area: even over the surface; points: denser where the input is denser"},
    )
    projection: Literal["plane", "snap", "none"] = attrs.field(
        default="plane", validator=_one_of("plane", "snap", "none"),
        metadata={"doc": "after each move: onto the local surface plane, onto the nearest input point, or not"},
    )
    init: Literal["farthest", "voxel", "random"] = attrs.field(
        default="farthest", validator=_one_of("farthest", "voxel", "random"),
        metadata={"doc": "initial sites: farthest-point order, voxel centroids, or weighted random samples"},
    )
    seed: int | None = attrs.field(
        default=None, validator=seed_value, metadata={"doc": "own seed; default: the generator the pipeline passes"}
    )
    neighbors: int = attrs.field(
        default=8, validator=at_least_one,
        metadata={"doc": "neighbours that give a face-less cloud's point its area and plane"},
    )
    samples_per_point: float = attrs.field(
        default=4.0, validator=positive,
        metadata={"doc": "density samples per output point, at least (more: finer cells, slower)"},
    )
    from_faces: bool = attrs.field(
        default=True, metadata={"doc": "when the cloud has faces, take the surface from its triangles"}
    )

    def __attrs_post_init__(self) -> None:
        if (self.n is None) == (self.ratio is None):
            raise ValueError("give exactly one of 'n' and 'ratio'")

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud = PointCloud.of(cloud, f"{type(self).__name__}: cloud")  # an N x 3 / N x 6 array works too
        return self.resample(cloud, rng)[0]

    def resample(self, cloud: PointCloud, rng: np.random.Generator) -> tuple[PointCloud, LloydReport]:
        """The resampled cloud, and a report of the iteration."""
        cloud.require(1, "lloyd sampling")
        if cloud.diagonal > MAX_EXTENT:  # its areas and energies would overflow
            raise InputError(f"lloyd sampling: the cloud spans {cloud.diagonal:.3g} (bounding-box diagonal), more than "
                             f"the {MAX_EXTENT:g} it handles: scale the data")
        count = self.n if self.n is not None else self._count_of_ratio(len(cloud))
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        density = _density(cloud, count, self, rng)
        threads = numba.get_num_threads()
        if len(density.samples) < SERIAL_BELOW:
            numba.set_num_threads(1)
        try:
            return self._iterate(density, count, rng)
        finally:
            numba.set_num_threads(threads)

    def _count_of_ratio(self, points: int) -> int:
        """``ratio`` x the input's count, under the cap that ``n`` has (checked here: only now is the count known)."""
        wanted = self.ratio * points  # a float: 1e300 x points must be refused, not overflow round()
        if not wanted <= MAX_SAMPLE_POINTS:
            shown = f"{wanted:,.0f}" if wanted < 1e18 else f"{wanted:.3g}"
            raise InputError(f"lloyd sampling: parameter 'ratio' = {self.ratio!r} asks for {shown} points from "
                             f"{points:,}; at most {MAX_SAMPLE_POINTS:,} may be asked for")
        return max(1, round(wanted))

    def warm_up(self) -> None:
        """Compile the kernels every kind of input takes (see regpipe.kit.warmup): a mesh, points, points with
        normals, and too few points for the count (their footprints are splatted)."""
        mesh, points = tiny_mesh(), tiny_cloud()
        with_normals = PointCloud(points.points, normals=points.points / np.linalg.norm(points.points, axis=1)[:, None])
        rng = np.random.default_rng(0)
        for cloud, count in ((mesh, 40), (points, 40), (with_normals, 40), (points, len(points) - 20)):
            attrs.evolve(self, n=count, ratio=None, iterations=3).sample(cloud, rng)

    def _iterate(self, density, count, rng) -> tuple[PointCloud, LloydReport]:
        spacing = math.sqrt(density.area / count)
        sites, site_of = _initial_sites(density, count, self.init, rng)
        run = _Iteration(density, sites, site_of)
        energies, reseeded, converged, max_move = [], 0, False, 0.0
        for _ in range(self.iterations):
            energies.append(run.assign())
            moved, new_sites = run.centroids(self.projection)
            max_move = float(moved.max()) if len(moved) else 0.0
            emptied = run.reseed(new_sites)
            reseeded += emptied
            run.move_to(new_sites)
            if emptied == 0 and max_move <= self.tol * spacing:
                converged = True
                break
        report = LloydReport(
            energy=tuple(energies), iterations=len(energies), converged=converged, max_move=max_move,
            max_move_rel=max_move / spacing if spacing > 0 else 0.0, spacing=spacing, reseeded=reseeded,
            samples=len(density.samples), full_searches=run.full_searches,
        )
        if self.projection == "snap":  # damped steps and reseeds can leave a site between input points
            run.snap_to_inputs()
        return run.output(), report


#: Largest bounding-box diagonal Lloyd resampling handles; beyond it areas and energies overflow.
MAX_EXTENT = 1e30


# density samples ---------------------------------------------------------------
@attrs.frozen
class _Density:
    """Weighted samples of the surface; for each, the plane to project onto and an input point near it."""

    samples: np.ndarray  # M x 3, in Z-order
    weights: np.ndarray  # M, summing to ``area`` (to M for a cloud that spans no area)
    plane_of: np.ndarray  # M: row in plane_centres / plane_normals
    plane_centres: np.ndarray
    plane_normals: np.ndarray
    origin: np.ndarray  # M: row in ``inputs`` of the input point each sample stands near
    inputs: np.ndarray  # the cloud's points
    area: float  # of the surface; 0 when the points span none
    input_normals: np.ndarray | None  # the cloud's normals, if it has them
    oriented_planes: bool  # plane normals are a mesh's, oriented: fit to give output points


def _density(cloud: PointCloud, count: int, options: LloydSampler, rng) -> _Density:
    wanted = max(count, math.ceil(options.samples_per_point * count))
    density = None
    if options.from_faces and cloud.faces is not None and len(cloud.faces):
        areas, normals = triangle_areas(cloud.points, cloud.faces)
        if areas.sum() > 0:
            density = _mesh_density(cloud, areas, normals, wanted, options.weighting)
    if density is None:
        density = _point_density(cloud, count, wanted, options, rng)
    order = spatial_order(density.samples)  # neighbouring samples close in memory: fewer cache misses
    return attrs.evolve(
        density, samples=density.samples[order], weights=density.weights[order],
        plane_of=density.plane_of[order], origin=density.origin[order],
    )


def _mesh_density(cloud: PointCloud, areas, normals, wanted: int, weighting: str) -> _Density:
    """A quadrature of the mesh: the centroids of its triangles, cut into m x m equal pieces, and its vertices.

    m grows with the triangle's area so that there are about ``wanted`` samples.  Each
    piece's centroid carries 3/4 of the piece's area and each vertex 1/12 of the area
    of every triangle around it (the rule exact for linear functions on a triangle),
    so the centroids the sites move to are the true surface's, up to the fineness of
    the pieces, without the noise of random samples; the vertices keep the cells
    faithful to where the input points are.
    """
    points, faces = cloud.points, cloud.faces
    area = float(areas.sum())
    used = np.flatnonzero(areas > 0)
    corners = faces[used].ravel()
    vertex_area = np.bincount(corners, weights=np.repeat(areas[used] / 3.0, 3), minlength=len(points))
    vertices = np.flatnonzero(vertex_area > 0)
    per_piece = area / max(1, wanted - len(vertices))
    pieces = np.maximum(1, np.round(np.sqrt(areas[used] / per_piece))).astype(np.int64)
    parts = []
    for m in np.unique(pieces):
        rows = used[pieces == m]
        lattice = _piece_centroids(int(m))  # m^2 x 2: coordinates along the edges from vertex 0
        a = points[faces[rows, 0]]
        ab, ac = points[faces[rows, 1]] - a, points[faces[rows, 2]] - a
        at = a[:, None, :] + lattice[None, :, :1] * ab[:, None, :] + lattice[None, :, 1:] * ac[:, None, :]
        nearest_corner = np.argmax(np.column_stack([1.0 - lattice.sum(axis=1), lattice]), axis=1)
        parts.append((
            at.reshape(-1, 3), np.repeat(0.75 * areas[rows] / m**2, m * m), np.repeat(rows, m * m),
            faces[rows][:, nearest_corner].reshape(-1), np.tile(lattice, (len(rows), 1)),
        ))
    centroids, weights, face_of, origin, lattice = (np.concatenate(column) for column in zip(*parts))
    vertex_weights = 0.25 * vertex_area[vertices]
    if weighting == "points":
        # the vertices' density, 1 / (a third of the area of their triangles), blended linearly inside
        inverse = np.divide(1.0, vertex_area, out=np.zeros_like(vertex_area), where=vertex_area > 0)
        blend = np.column_stack([1.0 - lattice.sum(axis=1), lattice])
        weights = weights * np.einsum("ij,ij->i", inverse[faces[face_of]], blend)
        vertex_weights = vertex_weights * inverse[vertices]
        scale = area / (weights.sum() + vertex_weights.sum())
        weights, vertex_weights = weights * scale, vertex_weights * scale
    a_face = np.zeros(len(points), np.int64)  # the plane of one triangle around each vertex
    a_face[corners] = np.repeat(used, 3)
    return _Density(
        samples=np.concatenate([centroids, points[vertices]]), weights=np.concatenate([weights, vertex_weights]),
        plane_of=np.concatenate([face_of, a_face[vertices]]), plane_centres=points[faces].mean(axis=1),
        plane_normals=normals, origin=np.concatenate([origin, vertices]), inputs=points, area=area,
        input_normals=cloud.normals, oriented_planes=True,
    )


def _piece_centroids(m: int) -> np.ndarray:
    """Centroids of the m^2 triangles of a triangle's regular subdivision, in edge coordinates (u, v)."""
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    up, down = (i + j) <= m - 1, (i + j) <= m - 2
    return np.concatenate([
        np.column_stack([i[up] + 1.0 / 3.0, j[up] + 1.0 / 3.0]),
        np.column_stack([i[down] + 2.0 / 3.0, j[down] + 2.0 / 3.0]),
    ]) / m


def _point_density(cloud: PointCloud, count: int, wanted: int, options: LloydSampler, rng) -> _Density:
    """The cloud's points weighted by the area each stands for, spread out when there are too few."""
    points = cloud.points
    size = len(points)
    k = min(options.neighbors, size - 1)
    if k > 0:
        tree = _kdtree(points)
        distances, neighbours = tree.query(points, k=k + 1, workers=-1)
        centres, values, frames = kernels.neighbourhood_frames(points, neighbours)
        reach = distances[:, -1]
        point_area = math.pi * reach**2 / k  # the k-th neighbour's disc, shared by its k points
        normals = np.ascontiguousarray(frames[:, 2])
    else:  # a single point
        centres, point_area, normals = points, np.zeros(1), np.zeros((1, 3))
    area = float(point_area.sum())
    origin = np.arange(size)
    if area == 0:  # the neighbourhoods collapse onto points: only those positions are left to choose from
        distinct = len(np.unique(points, axis=0))
        if count > distinct:
            raise InputError(
                f"lloyd sampling: cannot spread {count} points over a cloud of {distinct} distinct "
                f"position{'s' if distinct > 1 else ''} that spans no area"
            )
        return _Density(points, np.ones(size), origin, centres, normals, origin, points, 0.0, cloud.normals, False)
    weights = point_area if options.weighting == "area" else np.full(size, area / size)
    copies = math.ceil(wanted / size)
    samples = points
    if copies > 1:
        samples, origin = _splat(points, point_area, reach, values, frames, copies, rng)
        weights = np.repeat(weights / copies, copies)
    return _Density(samples, weights, origin, centres, normals, origin, points, area, cloud.normals, False)


def _splat(points, point_area, reach, values, frames, copies, rng) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` samples over each input point's footprint, and the row of the point each came from.

    The footprint is an ellipse along the principal axes of the point's
    neighbourhood, of the area the point stands for (its long axis no longer than
    the neighbourhood reaches) and stretched as the neighbourhood is, so a line of
    points gives a segment: the samples stay on the sampled surface.  Within it they
    follow a sunflower spiral turned by a random angle per point, evenly spread so
    that the cells' centroids carry little sampling noise.
    """
    spread = np.sqrt(np.clip(values[:, :2], 0.0, None))
    longest = spread[:, :1]
    shape = np.divide(spread, longest, out=np.zeros_like(spread), where=longest > 0)
    aspect = np.maximum(shape[:, 1:2], 1e-12)
    semi = np.minimum(np.sqrt(point_area[:, None] / (math.pi * aspect)), reach[:, None]) * shape  # pi a b = area
    j = np.arange(copies)
    radius = np.sqrt((j + 0.5) / copies)
    angle = j * (math.pi * (3.0 - math.sqrt(5.0))) + rng.random((len(points), 1)) * 2.0 * math.pi
    u = semi[:, :1] * radius * np.cos(angle)  # points x copies
    v = semi[:, 1:] * radius * np.sin(angle)
    samples = points[:, None, :] + u[..., None] * frames[:, None, 0] + v[..., None] * frames[:, None, 1]
    return samples.reshape(-1, 3), np.repeat(np.arange(len(points)), copies)


def spatial_order(points: np.ndarray) -> np.ndarray:
    """Rows of ``points`` in Z-order (Morton order) on a 2^21 grid over their bounding box."""
    low = points.min(axis=0)
    extent = float((points.max(axis=0) - low).max())
    if not extent > 0:
        return np.arange(len(points))
    cells = ((points - low) * ((2**21 - 1) / extent)).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for j in range(3):
        code |= _spread_bits(cells[:, j]) << np.uint64(j)
    return np.argsort(code, kind="stable")


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Two zero bits between consecutive bits of 21-bit integers."""
    v = v & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


# initial sites -----------------------------------------------------------------
def _initial_sites(density: _Density, count: int, init: str, rng) -> tuple[np.ndarray, np.ndarray | None]:
    """Initial sites in Z-order, and each sample's site when the method knows it (else None)."""
    samples, weights = density.samples, density.weights
    if init == "voxel":
        sites, site_of = _voxel_sites(samples, weights, count, density.area, rng)
    elif init == "farthest":
        start = int(_weighted_draw(weights, 1, rng)[0])
        # the grid spans all but the outermost samples, so that a few stray points do not stretch it
        low, high = np.percentile(samples, [0.5, 99.5], axis=0)
        chosen, site_of = kernels.farthest_points(samples, count, start, low, high)
        sites = samples[chosen]
    else:
        sites, site_of = samples[_weighted_draw(weights, count, rng)], None
    order = spatial_order(sites)
    if site_of is not None:
        site_of = np.argsort(order)[site_of]
    return np.ascontiguousarray(sites[order]), site_of


def _weighted_draw(weights: np.ndarray, count: int, rng) -> np.ndarray:
    """``count`` distinct rows, drawn with probability proportional to weight (an exponential race)."""
    with np.errstate(divide="ignore"):
        keys = rng.exponential(size=len(weights)) / weights  # weight 0: key inf, drawn last
    if count >= len(weights):
        return np.argsort(keys, kind="stable")[:count]
    return np.sort(np.argpartition(keys, count - 1)[:count])


def _voxel_sites(samples, weights, count, area, rng):
    """One site per occupied voxel, at the weighted centroid of its samples; the edge tuned to give about n voxels.

    The heaviest ``count`` voxels are kept (the lightest are slivers at the surface's
    edges); too few voxels are topped up with weighted random samples.
    """
    low = samples.min(axis=0)
    diagonal = float(np.linalg.norm(samples.max(axis=0) - low))
    size = math.sqrt(area / count) if area > 0 else diagonal / math.sqrt(count)
    best = None
    for _ in range(12):
        if not size > 0:
            break
        voxel, voxels = _voxels(samples, low, size)
        if voxels >= count and (best is None or voxels < best[1]):
            best = voxel, voxels
        if count <= voxels <= 1.1 * count:
            break
        size *= min(2.0, max(0.5, math.sqrt(voxels / count)))  # on a surface, voxels go as size^-2
    voxel, voxels = best if best is not None else _voxels(samples, low, size) if size > 0 else (
        np.zeros(len(samples), np.int64), 1)
    mass = np.bincount(voxel, weights=weights, minlength=voxels)
    sums = np.stack([np.bincount(voxel, weights=weights * samples[:, j], minlength=voxels) for j in range(3)], axis=1)
    kept = np.flatnonzero(mass > 0)
    kept = kept[np.argsort(-mass[kept], kind="stable")[:count]]
    sites = sums[kept] / mass[kept, None]
    site_of_voxel = np.zeros(voxels, np.int64)  # samples of dropped voxels start from site 0: the search fixes them
    site_of_voxel[kept] = np.arange(len(kept))
    if len(sites) < count:
        extra = _weighted_draw(weights, count - len(sites), rng)
        sites = np.concatenate([sites, samples[extra]])
    return sites, site_of_voxel[voxel]


def _voxels(samples, low, size):
    """Each sample's voxel (numbered from 0) and the number of occupied voxels."""
    cells = np.floor((samples - low) / size).astype(np.int64)
    extent = cells.max(axis=0) + 1
    if float(np.prod(extent.astype(np.float64))) < 2.0**62:
        keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
        _, voxel = np.unique(keys, return_inverse=True)
    else:
        _, voxel = np.unique(cells, axis=0, return_inverse=True)
    voxel = voxel.reshape(-1)
    return voxel, int(voxel.max()) + 1


# the iteration -----------------------------------------------------------------
class _Iteration:
    """The state of one Lloyd run: the sites, each sample's site, and the candidate graph."""

    def __init__(self, density: _Density, sites: np.ndarray, site_of: np.ndarray | None) -> None:
        self.density = density
        self.samples = density.samples
        self.sites = np.ascontiguousarray(sites, dtype=np.float64)
        self.count = len(sites)
        self.cold = site_of is None  # no earlier site to start from: the first assignment searches everything
        self.site_of = np.zeros(len(self.samples), np.int64) if site_of is None else site_of.astype(np.int64)
        self.distance2 = np.zeros(len(self.samples))
        self.filled = np.ones(self.count, dtype=bool)
        self.full_searches = 0
        self.neighbours = self.radius = None
        self.typical_radius = np.inf
        self.drift = np.zeros(self.count)  # how far each site moved since the graph was built
        self.stale = True
        self.last_step = np.zeros((self.count, 3))
        self.step_scale = np.ones(self.count)
        self.second = np.zeros(len(self.samples))  # lower bounds on the distance to the second-nearest site
        self.slack = 0.0  # the longest site move since the last assignment

    def assign(self) -> float:
        """Give every sample its exact nearest site; return the quantization energy."""
        if self.cold:
            self.distance2, self.site_of = self._search(self.samples)
            self.full_searches += len(self.samples)
            self.cold = False
        else:
            if self.stale or self.drift.max() > REBUILD_DRIFT * self.typical_radius:
                self._build_graph()
            # sites outside a site's list were >= radius away at build time; drift can only shrink that
            certain = self.radius - self.drift - self.drift.max()
            unsure = kernels.assign_from_graph(
                self.samples, self.sites, self.site_of, self.distance2, self.second, self.slack,
                self.neighbours, certain,
            )
            redo = np.flatnonzero(unsure)
            if len(redo):
                self.distance2[redo], self.site_of[redo] = self._search(self.samples[redo])
                self.full_searches += len(redo)
            self.stale = len(redo) > REBUILD_UNSURE * len(self.samples)
        self.slack = 0.0
        return float(self.density.weights @ self.distance2)

    def _search(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tree = _kdtree(self.sites)
        distances, rows = tree.query(points, k=1, workers=-1)
        return distances**2, rows.astype(np.int64)

    def _build_graph(self) -> None:
        width = min(GRAPH_NEIGHBOURS, self.count)
        tree = _kdtree(self.sites)
        distances, rows = tree.query(self.sites, k=width, workers=-1)
        self.neighbours = np.ascontiguousarray(rows.reshape(self.count, width), dtype=np.int64)
        if width == self.count:  # the lists hold every site: nothing lies outside them
            self.radius = np.full(self.count, np.inf)
        else:
            self.radius = distances[:, -1].copy()
            self.typical_radius = float(np.median(self.radius))
        self.drift[:] = 0.0
        self.stale = False

    def centroids(self, projection: str) -> tuple[np.ndarray, np.ndarray]:
        """New sites (each cell's weighted centroid, projected), and how far each filled cell's site moves."""
        d, k = self.density, kernels
        new, self.filled = k.cell_centroids(self.samples, d.weights, self.site_of, self.sites)
        if projection != "none":
            closest = k.closest_in_cell(self.samples, self.site_of, new)
            k.project_sites(new, closest, self.filled, PROJECTIONS[projection],
                            d.plane_of, d.plane_centres, d.plane_normals, d.inputs, d.origin)
        # Projection onto the local planes can keep a site hopping round a cycle of positions
        # forever; damping steps that turn back stops that.  A shorter step towards the
        # centroid still lowers the energy.
        moved = k.damp_steps(self.sites, new, self.last_step, self.step_scale)
        return moved[self.filled], new

    def reseed(self, new: np.ndarray) -> int:
        """Move the sites of empty cells onto the worst-covered samples, one per cell; return how many."""
        empty = np.flatnonzero(~self.filled)
        if not len(empty):
            return 0
        usable = np.flatnonzero(self.density.weights > 0)
        far = self.distance2[usable]
        take = min(len(usable), 8 * len(empty) + 64)
        picks = self._one_per_cell(usable, far, take, len(empty))
        if len(picks) < len(empty) and take < len(usable):
            picks = self._one_per_cell(usable, far, len(usable), len(empty))
        if len(picks) < len(empty):  # fewer covered cells than empty ones: any far samples will do
            order = usable[np.argsort(-far, kind="stable")]
            picks = np.concatenate([picks, order[~np.isin(order, picks)][: len(empty) - len(picks)]])
        empty = empty[: len(picks)]
        new[empty] = self.samples[picks]
        self.last_step[empty] = 0.0
        self.step_scale[empty] = 1.0
        self.stale = True
        return len(empty)

    def _one_per_cell(self, usable, far, take, wanted):
        top = np.argpartition(-far, take - 1)[:take] if take < len(far) else np.arange(len(far))
        top = top[np.argsort(-far[top], kind="stable")]
        _, first = np.unique(self.site_of[usable[top]], return_index=True)
        return usable[top[np.sort(first)]][:wanted]

    def move_to(self, new: np.ndarray) -> None:
        self.slack = max(self.slack, kernels.advance(self.sites, np.ascontiguousarray(new), self.drift))

    def snap_to_inputs(self) -> None:
        inputs = self.density.inputs
        nearest = _kdtree(inputs).query(self.sites, k=1, workers=-1)[1]
        self.move_to(inputs[nearest])

    def output(self) -> PointCloud:
        """The sites as a cloud, with the surface normal where each sits when one is known."""
        density = self.density
        if density.input_normals is None and not density.oriented_planes:
            return PointCloud(self.sites)
        self.assign()
        closest = kernels.closest_in_cell(self.samples, self.site_of, self.sites)
        lonely = np.flatnonzero(closest < 0)
        if len(lonely):
            tree = _kdtree(self.samples)
            closest[lonely] = tree.query(self.sites[lonely], k=1, workers=-1)[1]
        if density.input_normals is not None:
            return PointCloud(self.sites, normals=density.input_normals[density.origin[closest]])
        return PointCloud(self.sites, normals=density.plane_normals[density.plane_of[closest]])


@hookimpl
def regpipe_components():
    return [Component("sampler", "lloyd", LloydSampler, aliases=("cvt",))]
