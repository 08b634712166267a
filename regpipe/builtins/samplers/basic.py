"""Built-in samplers: identity, random and voxel."""

from __future__ import annotations

import math

import attrs
import numpy as np

from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl
from regpipe.kit.validators import at_least_one, open_unit_interval, point_count, positive, seed_value


@attrs.frozen
class IdentitySampler:
    """Keep every point (faces included)."""

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud = PointCloud.of(cloud, f"{type(self).__name__}: cloud")  # an N x 3 / N x 6 array works too
        return attrs.evolve(cloud)  # a new cloud, as every sampler returns; its read-only arrays are shared, not copied


@attrs.frozen
class RandomSampler:
    """Uniformly random subset without replacement, of n points or a ratio of them."""

    n: int | None = attrs.field(default=None, validator=at_least_one, metadata={"doc": "points to keep"})
    ratio: float | None = attrs.field(
        default=None, validator=open_unit_interval, metadata={"doc": "fraction of points to keep"}
    )
    seed: int | None = attrs.field(
        default=None, validator=seed_value, metadata={"doc": "own seed; default: the generator the pipeline passes"}
    )

    def __attrs_post_init__(self) -> None:
        if (self.n is None) == (self.ratio is None):
            raise ValueError("give exactly one of 'n' and 'ratio'")

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud = PointCloud.of(cloud, f"{type(self).__name__}: cloud")  # an N x 3 / N x 6 array works too
        cloud.require(1, "random sampling")
        count = self.n if self.n is not None else max(1, round(self.ratio * len(cloud)))
        if count >= len(cloud):
            return cloud.select(np.arange(len(cloud)))
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        chosen = np.sort(rng.choice(len(cloud), size=count, replace=False))
        return cloud.select(chosen)


@attrs.frozen
class VoxelSampler:
    """One point per occupied voxel, at the centroid of the points inside it.

    The grid starts half a voxel below the cloud's minimum corner, as Open3D's
    voxel_down_sample does, so both give the same voxels.  Normals, when
    present, are averaged per voxel and renormalised.

    Give the voxel edge (``size``) or about how many points to keep
    (``points``): the edge is then searched for, by the occupied-voxel count,
    to within ``POINTS_TOLERANCE`` of it (an edge that keeps fewer points than
    asked when the count cannot be met closer, as voxels are whole).
    """

    size: float | None = attrs.field(default=None, validator=positive, metadata={"doc": "voxel edge length"})
    points: int | None = attrs.field(default=None, validator=point_count, metadata={
        "doc": "about how many points to keep, when size is None: the edge is chosen from the cloud"})

    def __attrs_post_init__(self) -> None:
        if (self.size is None) == (self.points is None):
            raise ValueError("give exactly one of 'size' and 'points'")

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud = PointCloud.of(cloud, f"{type(self).__name__}: cloud")  # an N x 3 / N x 6 array works too
        cloud.require(1, "voxel sampling")
        points = cloud.points
        size = self.size if self.size is not None else edge_for(points, self.points)
        if size is None:  # as many points asked for as there are: every voxel holds one
            return cloud.select(np.arange(len(cloud)))
        counts, sums, normal_sums = _grid(points, size, cloud.normals)
        centroids = sums / counts[:, None]
        normals = None
        if cloud.normals is not None:
            length = np.linalg.norm(normal_sums, axis=1, keepdims=True)
            normals = np.divide(normal_sums, length, out=np.zeros_like(normal_sums), where=length > 0)
        return PointCloud(centroids, normals=normals)

    def warm_up(self) -> None:
        """Compile (or load) the grouping kernel (see regpipe.kit.warmup), on points with normals and without."""
        from regpipe.kit.warmup import tiny_cloud  # imports numba: only when warming up

        cloud = tiny_cloud()
        _grid(cloud.points, 0.3, None)
        _grid(cloud.points, 0.3, cloud.points)


#: How close to the asked-for count ``voxel(points=N)`` keeps (relative).
POINTS_TOLERANCE = 0.02


def _voxels(points: np.ndarray, size: float) -> np.ndarray:
    """Each occupied voxel's point count, for edge ``size``."""
    counts, _, _ = _grid(points, size, None)
    return counts


def _grid(points: np.ndarray, size: float, normals: np.ndarray | None):
    """Each occupied voxel's point count, the sums of its points and of its normals (None without normals),
    for edge ``size``; the voxels in the order of their cell (x, then y, then z), as np.unique of the keys gave.

    One hashing pass over the points (voxel_kernel.voxel_sums): bitwise the numbers that np.unique of the keys
    and np.bincount gave before (tests/test_samplers.py checks them against a plain numpy reference).
    """
    from regpipe.builtins.samplers.voxel_kernel import bounds, voxel_sums  # numba: imported when first used

    points = _frozen(points)
    low, high = bounds(points)
    origin = low - 0.5 * size
    # Judge the grid in floating point first: a cast of too many cells to int64 would silently wrap.
    with np.errstate(over="ignore"):
        cells_per_axis = (high - low) / size + 2.0  # + the half-voxel margin and the floor
        too_many = float(np.prod(cells_per_axis)) >= 2.0**62  # inf on overflow: also too many
    if too_many:
        raise InputError(f"voxel size {size} is too small for a cloud of extent {high - low}")
    # The largest cell on each axis is the largest point's: floor((x - origin) / size) never decreases with x.
    extent = np.floor((high - origin) / size).astype(np.int64) + 1
    return voxel_sums(points, None if normals is None else _frozen(normals), origin, float(size), extent)


def _frozen(array: np.ndarray) -> np.ndarray:
    """A read-only, C-ordered float64 view (or copy): the one array type the kernel is compiled for, as a
    PointCloud's arrays are (a writable array would compile a second specialisation)."""
    array = np.ascontiguousarray(array, dtype=np.float64)
    if array.flags.writeable:
        array = array.view()
        array.flags.writeable = False
    return array


def edge_for(points: np.ndarray, wanted: int, steps: int = 30) -> float | None:
    """A voxel edge that keeps about ``wanted`` of ``points`` (None: keep them all, there are no more).

    Bisection on the edge's logarithm between one that keeps every distinct point and the cloud's extent
    (one voxel), stopping within POINTS_TOLERANCE; of the edges tried, the one nearest the count without
    exceeding it by more than the tolerance.
    """
    if wanted >= len(points):
        return None
    from regpipe.builtins.samplers.voxel_kernel import bounds

    lowest, highest = bounds(_frozen(points))
    extent = float(np.max(highest - lowest))
    if not extent > 0.0:  # one place: one voxel
        return 1.0
    low, high = extent * 1e-6, extent * 2.0  # high keeps one point; low (nearly) every one
    best, best_miss = high, math.inf
    for _ in range(steps):
        size = math.sqrt(low * high)
        counts = _voxels(points, size)
        kept = len(counts)
        miss = abs(kept - wanted) / wanted
        if kept <= wanted * (1 + POINTS_TOLERANCE) and miss < best_miss:
            best, best_miss = size, miss
        if miss <= POINTS_TOLERANCE:
            break
        low, high = (size, high) if kept > wanted else (low, size)
    return best


@hookimpl
def regpipe_components():
    return [
        Component("sampler", "identity", IdentitySampler),
        Component("sampler", "random", RandomSampler),
        Component("sampler", "voxel", VoxelSampler),
    ]
