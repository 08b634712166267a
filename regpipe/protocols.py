"""The three roles a pipeline is made of.

A component is any object with the methods below; it need not inherit from
anything.  Components are configured once (at construction) and then used many
times, so configuration errors surface before any data is touched.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from regpipe.cloud import PointCloud
from regpipe.result import RegistrationResult
from regpipe.transform import RigidTransform


@runtime_checkable
class Sampler(Protocol):
    """Turns one cloud into another (thinning, resampling, filtering).

    Contract: ``sample`` returns a new :class:`PointCloud` and never modifies its
    input.  All randomness comes from ``rng`` (or from a seed the sampler was
    configured with), so the same generator state gives the same output.
    """

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> PointCloud: ...


@runtime_checkable
class NeighborIndex(Protocol):
    """Exact nearest-neighbour search over a fixed set of target points.

    Contract: ``build`` indexes an N x 3 float64 array and returns the object to
    query (usually ``self``).  ``query`` takes M x 3 points and returns
    ``(distances, indices)``, two length-M arrays (float64, int64): the Euclidean
    distance to, and row of, the nearest target point.  With ``max_distance``,
    points with no target point within that distance get distance ``inf`` and
    index ``-1``.  Which of several equidistant points is returned is unspecified.

    ``hint``, when given, is a length-M int64 array of earlier answers for the
    same query points (say, the previous ICP iteration's indices), ``-1`` where
    there is none.  It may only make the search faster, never change its
    answer: a wrong hint still gives the exact nearest neighbour.  Indexes that
    cannot use hints accept and ignore them.  Callers should check that
    ``query`` has a ``hint`` parameter before passing one, since indexes written
    before it existed do not.
    """

    def build(self, points: np.ndarray) -> NeighborIndex: ...

    def query(
        self, points: np.ndarray, max_distance: float | None = None, hint: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]: ...


@runtime_checkable
class Registrar(Protocol):
    """Estimates the rigid transform that maps ``source`` onto ``target``.

    Contract: starts from ``initial`` and returns a :class:`RegistrationResult`
    whose transform maps source points into the target frame.  ``index`` has
    been built on ``target.points``; registrars with a search of their own
    ignore it and set the class attribute ``uses_index = False`` so the pipeline
    does not build one.  A registrar never returns a NaN or non-rigid transform:
    when it cannot proceed it stops, ``converged=False``, and says why in
    ``stop_reason``.
    """

    def register(
        self,
        source: PointCloud,
        target: PointCloud,
        initial: RigidTransform,
        index: NeighborIndex | None,
    ) -> RegistrationResult: ...


KINDS = {"sampler": Sampler, "index": NeighborIndex, "registrar": Registrar}
