"""Lengths from the data: a cloud's point spacing sets every length a user leaves unset.

A bound or radius fixed in metres suits one sensor; one fixed as a fraction
of the bounding box suits no density in particular (a 1% voxel is finer than
the points of a 400-point scan).  The median distance from a point to its
nearest neighbour, the *spacing*, is what a correspondence bound, a normal's
neighbourhood and a feature voxel should be counted in.  :func:`point_spacing`
measures it on a strided subset through any built index; :class:`DataScale`
carries it with the extent to the components.

A component whose lengths default to "from the data" defines
``scaled(scale) -> component``: a copy with those lengths set (explicit ones
kept).  The pipeline measures the scale once per run, calls it, and records
what was chosen (regpipe.pipeline.Chosen); a component used on its own calls
``scaled(DataScale.measure(...))`` itself.
"""

from __future__ import annotations

import math
from typing import Any

import attrs
import numpy as np

from regpipe.cloud import PointCloud

#: The correspondence bound, in point spacings, that the data suggests: a point on the shared surface lies within
#: about one spacing of its nearest target point, so three leave room for noise and a small misalignment.
BOUND_SPACINGS = 3.0
#: How many coincident copies of a point the spacing looks past (merged scans, repeated rows).
COINCIDENT_LOOK_PAST = 2
#: How many points of a cloud the spacing is measured on (a strided subset: the same points every run).
SPACING_SAMPLES = 2000


def point_spacing(points: np.ndarray, index, samples: int = SPACING_SAMPLES) -> float:
    """Median distance from a point to its nearest other point, over a strided subset of ``points``.

    ``index`` is built on ``points`` and answers ``query_knn`` (every
    built-in index does).  Coincident points (distance 0) are looked past,
    up to COINCIDENT_LOOK_PAST of them; a cloud of one point, or all at one
    place, has spacing 0.
    """
    if len(points) < 2:
        return 0.0
    subset = points[:: max(1, len(points) // samples)]
    distances, _ = index.query_knn(subset, 2)  # itself and its nearest: enough unless that one is a copy
    if distances[:, 0].max() == 0.0 and (distances[:, 1] > 0.0).all() and np.isfinite(distances[:, 1]).all():
        return float(np.median(distances[:, 1]))
    distances, _ = index.query_knn(subset, min(len(points), COINCIDENT_LOOK_PAST + 2))
    apart = np.isfinite(distances) & (distances > 0.0)
    has = apart.any(axis=1)
    nearest = distances[has, np.argmax(apart[has], axis=1)]  # each row's first positive distance
    return float(np.median(nearest)) if len(nearest) else 0.0


def _finite_non_negative(instance, attribute, value) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{attribute.name} must be a finite number >= 0, got {value!r}")


@attrs.frozen
class DataScale:
    """The lengths of one registration problem, measured on the clouds as the registrar gets them.

    ``spacing`` and ``source_spacing``: each cloud's median nearest-neighbour
    distance (:func:`point_spacing`); ``diagonal``: the target's bounding-box
    diagonal.  :meth:`coarser` is the larger spacing: what both clouds resolve.
    """

    spacing: float = attrs.field(validator=_finite_non_negative)
    source_spacing: float = attrs.field(validator=_finite_non_negative)
    diagonal: float = attrs.field(validator=_finite_non_negative)

    @property
    def coarser(self) -> float:
        return max(self.spacing, self.source_spacing)

    def length(self, spacings: float) -> float:
        """``spacings`` of the coarser cloud's spacing; a thousandth of the diagonal per spacing when the
        clouds have no spacing (coincident points), and inf when they have no extent either (every point at one
        place: no length is too short or too long)."""
        unit = self.coarser if self.coarser > 0.0 else 1e-3 * self.diagonal
        return spacings * unit if unit > 0.0 else math.inf

    @classmethod
    def measure(cls, source: PointCloud, target: PointCloud, target_index=None, source_index=None) -> DataScale:
        """Both spacings and the target's diagonal; ``target_index`` (built on the target) and ``source_index``
        (on the source) are searched when given, else a k-d tree is built for each (regpipe.kit.kdtree)."""
        from regpipe.kit.kdtree import KDTreeIndex

        if target_index is None or not hasattr(target_index, "query_knn"):
            target_index = KDTreeIndex().build(target.points)
        if source_index is None or not hasattr(source_index, "query_knn"):
            source_index = KDTreeIndex().build(source.points)
        return cls(point_spacing(target.points, target_index), point_spacing(source.points, source_index),
                   target.diagonal)


def scaled(component: Any, scale: DataScale) -> Any:
    """``component.scaled(scale)`` where it has that method (its data-derived lengths set), else itself."""
    method = getattr(component, "scaled", None)
    return component if method is None else method(scale)


def chosen_values(before: Any, after: Any) -> dict[str, Any]:
    """The parameters ``scaled`` set: attrs fields whose value changed (name -> new value), in field order."""
    if before is after or not attrs.has(type(before)) or type(after) is not type(before):
        return {}
    return {f.name: getattr(after, f.name) for f in attrs.fields(type(before))
            if getattr(before, f.name) != getattr(after, f.name)}
