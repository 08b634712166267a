"""Points drawn uniformly by area on a mesh's triangles: a helper and the ``surface`` sampler."""

from __future__ import annotations

import attrs
import numpy as np

from regpipe.kit.validators import point_count, seed_value
from regpipe.cloud import PointCloud
from regpipe.component import Component
from regpipe.errors import InputError
from regpipe.hookspecs import hookimpl


@attrs.frozen
class SurfaceSamples:
    """Points on a mesh: where each lies (triangle and barycentric coordinates) and the triangle's unit normal."""

    points: np.ndarray  # n x 3
    faces: np.ndarray  # n: row of the triangle each point lies on
    barycentric: np.ndarray  # n x 3: weights of the triangle's three vertices
    normals: np.ndarray  # n x 3: unit normal of that triangle (right-hand rule on its vertex order)


def triangle_areas(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Area and unit normal of each triangle (normal 0 for a triangle of zero area)."""
    a, b, c = (points[faces[:, j]] for j in range(3))
    cross = np.cross(b - a, c - a)
    twice = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, twice[:, None], out=np.zeros_like(cross), where=twice[:, None] > 0)
    return 0.5 * twice, normals


def sample_surface(cloud: PointCloud, count: int, rng: np.random.Generator) -> SurfaceSamples:
    """``count`` points, independent and uniformly distributed over the area of the cloud's triangles.

    A triangle is chosen with probability proportional to its area, then a point in
    it by the square-root map of two uniform numbers, which is uniform on the triangle.
    """
    if cloud.faces is None or not len(cloud.faces):
        raise InputError("surface sampling needs a mesh: the cloud has no faces")
    if count < 0:
        raise InputError(f"surface sampling: the point count must be >= 0, got {count}")
    areas, normals = triangle_areas(cloud.points, cloud.faces)
    total = float(areas.sum())
    if not total > 0:
        raise InputError("surface sampling: every triangle of the mesh has zero area")
    cumulative = np.cumsum(areas)
    chosen = np.searchsorted(cumulative, rng.random(count) * cumulative[-1], side="right")
    np.minimum(chosen, len(areas) - 1, out=chosen)  # a draw of exactly the total
    u, v = rng.random(count), rng.random(count)
    root = np.sqrt(u)
    weights = np.column_stack([1.0 - root, root * (1.0 - v), root * v])
    corners = cloud.points[cloud.faces[chosen]]  # count x 3 vertices x 3 coordinates
    points = np.einsum("nk,nkj->nj", weights, corners)
    return SurfaceSamples(points, chosen, weights, normals[chosen])


@attrs.frozen
class SurfaceSampler:
    """n points drawn uniformly by area on the mesh's triangles (needs faces).

    Normals are the triangles' normals, or the barycentric blend of the vertex
    normals when the mesh has them.
    """

    n: int = attrs.field(validator=point_count, metadata={"doc": "points to draw"})
    seed: int | None = attrs.field(
        default=None, validator=seed_value, metadata={"doc": "own seed; default: the generator the pipeline passes"}
    )

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
        cloud = PointCloud.of(cloud, f"{type(self).__name__}: cloud")  # an N x 3 / N x 6 array works too
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        drawn = sample_surface(cloud, self.n, rng)
        normals = drawn.normals
        if cloud.normals is not None:
            blended = np.einsum("nk,nkj->nj", drawn.barycentric, cloud.normals[cloud.faces[drawn.faces]])
            length = np.linalg.norm(blended, axis=1, keepdims=True)
            normals = np.where(length > 0, blended / np.where(length > 0, length, 1.0), drawn.normals)
        return PointCloud(drawn.points, normals=normals)


@hookimpl
def regpipe_components():
    return [Component("sampler", "surface", SurfaceSampler)]
