"""Farthest-point sampling, and the hook that hands it to regpipe."""

from __future__ import annotations

import attrs
import numpy as np
import regpipe
from regpipe.kit import point_count


@attrs.frozen
class FarthestPointSampler:
    """Farthest-point sampling: start at a random point, then keep the point farthest from all kept so far.

    Spreads the kept points evenly over the surface, whatever the density of
    the input.  Costs n passes over the cloud.
    """

    n: int = attrs.field(validator=point_count, metadata={"doc": "points to keep"})

    def sample(self, cloud: regpipe.PointCloud, rng: np.random.Generator) -> regpipe.PointCloud:
        cloud.require(1, "farthest-point sampling")
        if self.n >= len(cloud):
            return cloud.select(np.arange(len(cloud)))
        points = cloud.points
        kept = np.empty(self.n, dtype=np.int64)
        kept[0] = rng.integers(len(points))  # all randomness from the generator the pipeline passes
        gap = _squared_distances(points, points[kept[0]])  # to the nearest kept point
        for i in range(1, self.n):
            kept[i] = np.argmax(gap)
            np.minimum(gap, _squared_distances(points, points[kept[i]]), out=gap)
        return cloud.select(kept)


def _squared_distances(points: np.ndarray, point: np.ndarray) -> np.ndarray:
    offsets = points - point
    return np.einsum("ij,ij->i", offsets, offsets)


@regpipe.hookimpl
def regpipe_components():
    return [regpipe.Component("sampler", "example-farthest-point", FarthestPointSampler)]
