"""The iterative-closest-point loop, for registrars that pair points and fit a motion to the pairs.

:class:`ICPLoop` runs the loop every ICP variant shares: move the source,
pair it with the target through the pipeline's index (last iteration's
answers as hints), fit an update, stop by the named rules of
regpipe.kit.convergence, and record every iteration's history.  A variant
subclasses it and overrides what makes it different::

    weigh(matches)   -> per-pair weights: rejection and weighting (trimmed, robust kernels)
    update(matches)  -> the motion that best aligns the weighted pairs (default: closed-form, Kabsch)
    match(...)       -> the pairs themselves (the built-in ``icp`` fuses pairing and sums into one pass)
    prepare(...)     -> what is computed once per registration (normals, covariances), handed to match

Weighted pairs with weight 0 are rejected: they count neither in the fit
nor in the rmse and fitness the history records.
"""

from __future__ import annotations

import math
import time
from typing import Any

import attrs
import numpy as np
from numba import njit

from regpipe.cloud import PointCloud
from regpipe.errors import PluginError
from regpipe.kit import _steps  # C, built by pip install: the pose's 3 x 3 arithmetic
from regpipe.kit.alignment import DegenerateCorrespondences, best_fit_transform
from regpipe.kit.convergence import Cycle, MaxIterations, RelativeChange, SmallMotion, State, StopReason, TimeBudget
from regpipe.kit.index_checks import index_name, nearest
from regpipe.kit.scale import BOUND_SPACINGS, DataScale
from regpipe.kit.validators import at_least_one, count_or_zero, non_negative, positive, positive_or_infinite
from regpipe.kit.threads import run_ranges
from regpipe.protocols import BuiltIndex
from regpipe.result import IterationRecord, RegistrationResult
from regpipe.transform import ORTHONORMAL_TOL, RigidTransform

#: Fewest pairs that determine a rigid motion.
MIN_PAIRS = 3
#: An update that moves the points by less than this fraction of the correspondence bound has settled at it:
#: the bound halves (ICPLoop.next_bound).  Measured on real pairs (docs/registrars.md): halving only at
#: convergence runs out of iterations; following the motion closely loses a far start's pairs.
SETTLE_FRACTION = 0.05
#: The built-in variants' ``wide_points``: while the bound is wide the estimate is far from its end, and an even
#: subset of this many points pulls it in as well as every point would, at a fraction of the searches' cost (a
#: search far from the target surface costs several times one near it).  Measured on the real pairs
#: (docs/registrars.md, "A subset while the bound is wide"; benchmarks/stopping.py --parameter wide_points).
WIDE_POINTS = 8192
#: Points moved per thread at least (fewer: one thread; moving a point is a few nanoseconds).
MOVE_GRAIN = 32_768


@njit(nogil=True, cache=True)
def _move_rows(points, rotation, translation, out, first, last):
    for i in range(first, last):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for r in range(3):
            out[i, r] = rotation[r, 0] * x + rotation[r, 1] * y + rotation[r, 2] * z + translation[r]


def move_points(points, rotation, translation, out):
    """out = points @ rotation.T + translation, row by row (no BLAS call, no temporaries; large clouds on threads)."""
    run_ranges(lambda first, last: _move_rows(points, rotation, translation, out, first, last), len(points),
               grain=MOVE_GRAIN)


def subset_like(array: np.ndarray, selected: np.ndarray) -> np.ndarray:
    """``selected`` (rows of ``array``) as a C-contiguous array, read-only where ``array`` is: what a compiled
    kernel was warmed up on stays what it gets (numba compiles a read-only and a writable array apart)."""
    out = np.ascontiguousarray(selected)
    if not array.flags.writeable:
        out.setflags(write=False)
    return out


def min_motion_bound_field(default: float):
    """ICPLoop's ``min_motion_bound`` parameter with this default (the surface variants stop sooner)."""
    return attrs.field(default=default, validator=non_negative,
                       metadata={"doc": "also stop when an update moves the points less than this fraction of the "
                                        "end correspondence bound, or two bring them back within it (RMS; 0: off)"})


def wide_points_field(default: int):
    """ICPLoop's ``wide_points`` parameter with this default: a variant whose ``prepared_for`` is right for its
    ``prepare`` may pair a subset while the bound is wide (the built-ins default to WIDE_POINTS)."""
    return attrs.field(default=default, validator=count_or_zero,
                       metadata={"doc": "while the bound is wider than its end, pair only an even strided subset of "
                                        "about this many source points (0: every point at every bound)"})


@attrs.frozen
class Pairing:
    """What ``match`` pairs in one iteration: the source under the current estimate, and the target."""

    moved: np.ndarray  # the source points moved by the estimate, N x 3 (a buffer the loop reuses)
    rotation: np.ndarray  # the current estimate
    translation: np.ndarray
    target: np.ndarray  # the target's points
    index: BuiltIndex  # built on them
    hint: np.ndarray | None  # last iteration's rows, None at iteration 0
    prepared: Any = None  # what prepare() returned
    bound: float | None = None  # this iteration's correspondence bound (None: none)


@attrs.frozen
class Matches:
    """One iteration's pairs: moved source point i with target row ``rows[i]`` (-1: none).

    ``weights`` (None: every pair counts fully) are in [0, 1] per source
    point; ``count`` and ``rmse`` are over the pairs kept (a row and a
    weight > 0), as the history records them.  Subclasses carry what their
    own ``update`` needs instead of the arrays: ``regpipe.kit.surface.PlaneMatches``
    holds normal equations (docs/writing-plugins.md, "A point-to-plane variant").
    """

    rows: np.ndarray
    count: int
    rmse: float
    moved: np.ndarray | None = None  # the moved source points, N x 3
    target: np.ndarray | None = None  # the target's points
    distances: np.ndarray | None = None
    weights: np.ndarray | None = None

    def kept(self) -> np.ndarray:
        """The source rows of the kept pairs."""
        keep = self.rows >= 0
        if self.weights is not None:
            keep &= self.weights > 0
        return np.flatnonzero(keep)


@attrs.frozen(kw_only=True)
class ICPLoop:
    """Base class of ICP registrars: the loop, its parameters and stopping rules; subclasses choose pairs and fit.

    Pairs farther apart than the correspondence bound are rejected.  The
    bound starts at ``initial_correspondence_distance`` and shrinks as the
    estimate settles (:meth:`next_bound`), down to
    ``max_correspondence_distance``: wide enough at first to pull a start a
    few degrees off into place, tight at the end, where only pairs on the
    shared surface should count.  Left unset, both come from the data
    (:meth:`scaled`): the end bound ``correspondence_spacings`` point
    spacings, the start ``initial_correspondence_rel`` of the target's
    diagonal.  A ``max_correspondence_distance`` given alone is a fixed bound;
    ``inf`` keeps every pair.

    Stops at the first of: rmse and fitness change by less than their relative
    tolerances; an update moves the source points by less than
    ``min_motion_rel`` times the target diagonal, or ``min_motion_bound``
    times the end correspondence bound (RMS); two updates bring them back
    within that much of where they were (a cycle); ``max_iterations``;
    ``max_time_s`` seconds spent (checked after each iteration); fewer than 3
    pairs, or pairs that do not determine a motion (not converged; checked on
    the last pairs too when a converging rule stops the loop).  The first
    three count only once the bound has shrunk to its end.
    """

    max_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive_or_infinite,
        metadata={"infinite": True, "doc": "reject pairs farther apart, at the end (None: correspondence_spacings x the point "
                         "spacing; inf: keep all)"},
    )
    initial_correspondence_distance: float | None = attrs.field(
        default=None, validator=positive_or_infinite,
        metadata={"infinite": True, "doc": "the bound at the start, shrunk as the estimate settles down to "
                         "max_correspondence_distance (None: max_correspondence_distance when that is given, else "
                         "initial_correspondence_rel x the target diagonal)"},
    )
    correspondence_spacings: float = attrs.field(
        default=BOUND_SPACINGS, validator=positive,
        metadata={"doc": "the end bound in point spacings, when max_correspondence_distance is None"},
    )
    initial_correspondence_rel: float = attrs.field(
        default=0.1, validator=positive,
        metadata={"doc": "the start bound as a fraction of the target diagonal, when neither bound is given"},
    )
    max_iterations: int = attrs.field(default=30, validator=at_least_one, metadata={"doc": "iteration limit"})
    relative_rmse: float = attrs.field(default=1e-6, validator=non_negative, metadata={"doc": "rmse change to stop"})
    relative_fitness: float = attrs.field(
        default=1e-6, validator=non_negative, metadata={"doc": "fitness change to stop"}
    )
    min_motion_rel: float = attrs.field(
        default=1e-9,
        validator=non_negative,
        metadata={"doc": "stop when an update moves the points less than this, or two bring them back within it "
                         "(RMS, x target diagonal)"},
    )
    min_motion_bound: float = min_motion_bound_field(0.0)
    max_time_s: float | None = attrs.field(
        default=None,
        validator=positive,
        metadata={"doc": "stop after the iteration that passes this many seconds (None: no limit)"},
    )
    wide_points: int = wide_points_field(0)

    uses_index = True

    # what variants override ------------------------------------------------------------------------------
    def prepare(self, source: PointCloud, target: PointCloud, index: BuiltIndex) -> Any:
        """What the variant needs once per registration (normals, covariances); handed to ``match`` as ``prepared``.

        Runs inside the registration's time, before iteration 0.  Default: nothing.
        """
        return None

    def prepared_for(self, prepared: Any, rows: slice) -> Any:
        """``prepared`` for the source rows ``rows`` (the subset paired while the bound is wide, ``wide_points``).

        Default: ``prepared`` as it is, right when it holds nothing per source point (icp-plane's target normals);
        a variant whose ``prepare`` returns per-source-point arrays (gicp's source normals) returns their rows
        (through :func:`subset_like`, so its compiled kernels get the arrays they were warmed up on).
        """
        return prepared

    def match(self, pairing: Pairing) -> Matches:
        """Pair each moved source point with its nearest target point within the distance bound, then weigh."""
        moved, target, index = pairing.moved, pairing.target, pairing.index
        distances, rows = nearest(index, moved, pairing.bound, pairing.hint)
        check_rows(index, rows, len(target))
        matches = Matches(rows, 0, 0.0, moved, target, distances)
        weights = self.weigh(matches)
        if weights is not None:
            weights = np.asarray(weights, dtype=np.float64)
            if weights.shape != rows.shape or not np.all((weights >= 0) & (weights <= 1)):  # also catches NaN
                raise PluginError(f"{type(self).__name__}.weigh must return {len(rows)} weights in [0, 1]")
        matches = attrs.evolve(matches, weights=weights)
        kept = matches.kept()
        rmse = float(np.sqrt(np.mean(distances[kept] ** 2))) if len(kept) else 0.0
        return attrs.evolve(matches, count=len(kept), rmse=rmse)

    def weigh(self, matches: Matches) -> np.ndarray | None:
        """Per-pair weights in [0, 1] (0 rejects a pair); None keeps every pair at weight 1."""
        return None

    def update(self, matches: Matches) -> tuple[np.ndarray, np.ndarray]:
        """The rotation and translation that best align the kept pairs (weighted least squares, closed form).

        Raises DegenerateCorrespondences when the pairs do not determine a motion.
        """
        kept = matches.kept()
        weights = None if matches.weights is None else matches.weights[kept]
        return best_fit_transform(matches.moved[kept], matches.target[matches.rows[kept]], weights)

    def stopping_rules(self, target: PointCloud) -> tuple:
        """The rules checked after each iteration, in order (regpipe.kit.convergence)."""
        small = self.min_motion_rel * target.diagonal
        end = self.max_correspondence_distance
        if self.min_motion_bound > 0 and end is not None and math.isfinite(end):
            small = max(small, self.min_motion_bound * end)
        rules = (
            RelativeChange(self.relative_rmse, self.relative_fitness),
            SmallMotion(small),
            Cycle(small),  # back within what counts as no motion: settled, on either pose
            MaxIterations(self.max_iterations),
        )
        return rules + ((TimeBudget(self.max_time_s),) if self.max_time_s is not None else ())

    def scaled(self, scale: DataScale) -> ICPLoop:
        """This registrar with its unset lengths chosen from the data (regpipe.kit.scale); given ones kept."""
        if self.max_correspondence_distance is not None:  # given: the start bound is the given one, or the same
            return self
        end = scale.length(self.correspondence_spacings)
        start = self.initial_correspondence_distance
        if start is None:
            start = max(self.initial_correspondence_rel * scale.diagonal, end)
            return attrs.evolve(self, max_correspondence_distance=end, initial_correspondence_distance=start)
        return attrs.evolve(self, max_correspondence_distance=end)

    def unscaled(self) -> bool:
        """Whether a length is still to be chosen from the data (then ``register`` measures the scale itself)."""
        return self.max_correspondence_distance is None

    def next_bound(self, bound: float, previous: State, state: State, settled: bool) -> float:
        """The correspondence bound of the next iteration, never below max_correspondence_distance.

        Once the estimate settles at this bound (``settled``: a converging rule fired) or its last update moved
        the points by less than SETTLE_FRACTION of it, the bound halves, or drops to three times the pairs'
        rmse where that is less (a start already at the answer need not halve its way down).
        """
        if settled or state.motion < SETTLE_FRACTION * bound:
            return max(min(bound / 2.0, 3.0 * state.rmse), self.max_correspondence_distance)
        return bound

    # the loop ---------------------------------------------------------------------------------------------
    def register(
        self, source: PointCloud, target: PointCloud, initial: RigidTransform | None = None,
        index: BuiltIndex | None = None,
    ) -> RegistrationResult:
        """Register ``source`` onto ``target`` from ``initial`` (the identity by default), searching ``index`` (by
        default a k-d tree built here on the target): clouds may be N x 3 / N x 6 arrays, ``initial`` a 4 x 4."""
        name = type(self).__name__
        source, target = PointCloud.of(source, f"{name}: source"), PointCloud.of(target, f"{name}: target")
        initial = RigidTransform.identity() if initial is None else RigidTransform.of(initial, f"{name}: initial")
        if index is None:  # called directly, outside a pipeline
            from regpipe.kit.kdtree import KDTreeIndex

            index = KDTreeIndex().build(target.points)
        source.require(MIN_PAIRS, f"{name} (source)")
        target.require(MIN_PAIRS, f"{name} (target)")
        start = time.perf_counter()
        if self.unscaled():
            return self.scaled(DataScale.measure(source, target, index)).register(source, target, initial, index)
        src, dst = source.points, target.points
        rules = self.stopping_rules(target)
        end_bound = self.max_correspondence_distance
        bound = max(end_bound, self.initial_correspondence_distance or end_bound)
        prepared = self.prepare(source, target, index)
        rotation, translation = initial.rotation.copy(), initial.translation.copy()
        pose = initial.matrix
        # The source's centroid and covariance, moved along with it, give every update's motion without a pass
        # over the points.
        centre = np.array([column.mean() for column in src.T])  # numpy's mean(axis=0) on N x 3: ~10x slower
        centred = src - centre
        spread = (centred.T @ centred) * (1.0 / len(src))  # biased covariance (np.cov costs 5x on small clouds)
        history: list[IterationRecord] = []
        everything = (src, np.empty_like(src), prepared)  # one buffer for every iteration's moved source
        paired = everything  # (source points, their moved buffer, prepared) of the points paired now
        if bound > end_bound and 0 < self.wide_points < len(src):  # a wide bound: a strided subset will do
            rows = slice(None, None, -(-len(src) // self.wide_points))
            subset = subset_like(src, src[rows])
            paired = (subset, np.empty_like(subset), self.prepared_for(prepared, rows))
        hint = None  # last iteration's answers start this iteration's searches

        def measure(iteration: int, motion: float = 0.0, returned: float = math.inf) -> tuple[State, Matches]:
            nonlocal hint
            points, moved, ready = paired
            move_points(points, rotation, translation, moved)
            matches = self.match(Pairing(moved, rotation, translation, dst, index, hint, ready,
                                         None if math.isinf(bound) else bound))
            hint = matches.rows
            fitness = matches.count / len(points)
            transform = RigidTransform._checked(pose)  # pose: composed of checked steps (_steps.advance)
            elapsed = time.perf_counter() - start
            history.append(IterationRecord(iteration, elapsed, matches.rmse, fitness, matches.count, transform))
            return State(iteration, matches.rmse, fitness, motion, elapsed, returned), matches

        state, matches = measure(0)
        shrinks = 0
        last_r, last_t = rotation, translation  # the pose before the latest update (none yet: has_last False)
        has_last = False
        stop_reason, note = None, ""
        while stop_reason is None:
            if matches.count < MIN_PAIRS:
                stop_reason = StopReason.TOO_FEW_CORRESPONDENCES
                note = f"{matches.count} correspondences, at least {MIN_PAIRS} are needed"
                break
            try:
                step_r, step_t = self.update(matches)
            except DegenerateCorrespondences as exc:
                stop_reason, note = StopReason.DEGENERATE_CORRESPONDENCES, str(exc)
                break
            step_r, step_t = _step_arrays(step_r, step_t, name)
            before = (rotation, translation)  # the pose this update leaves: the next one may come back to it
            rotation, translation, pose, motion, returned, deviation = _steps.advance(
                rotation, translation, step_r, step_t, last_r, last_t, has_last, centre, spread)
            if not deviation <= ORTHONORMAL_TOL:
                raise PluginError(f"{name}.update returned a step whose rotation is not a rotation (max |R^T R - I| "
                                  f"= {deviation:.3g} of the pose it makes, or not finite, or a reflection)")
            (last_r, last_t), has_last = before, True
            previous = state
            state, matches = measure(previous.iteration + 1, motion, returned)
            for rule in rules:
                stop_reason = rule(previous, state)
                if stop_reason:
                    break
            if bound > end_bound and (stop_reason is None or stop_reason.converged):
                # settled (or not yet) at a wider bound than the end one: go on, with a bound that may shrink
                wider, bound = bound, self.next_bound(bound, previous, state, stop_reason is not None)
                if bound < end_bound * (1 + 1e-12):
                    bound = end_bound
                    if paired is not everything:  # at the end bound every point is paired (hints are per point)
                        paired, hint = everything, None
                shrinks += bound < wider
                stop_reason = None
        if stop_reason.converged:  # settled: but would the pairs it settled on determine the next step?
            try:
                self.update(matches)
            except DegenerateCorrespondences as exc:  # a sphere's turn, a plane's slide: not an estimate of it
                stop_reason, note = StopReason.DEGENERATE_CORRESPONDENCES, str(exc)
        last = history[-1]
        if shrinks:
            note = "; ".join(filter(None, [f"bound {max(end_bound, self.initial_correspondence_distance):.3g} shrunk {shrinks} "
                                           f"times to {bound:.3g}", note]))
        return RegistrationResult(
            transform=last.transform,
            converged=stop_reason.converged,
            iterations=last.iteration,
            fitness=last.fitness,
            inlier_rmse=last.rmse,
            stop_reason=stop_reason.value,
            history=history,
            notes=note,
        )

    def warm_up(self) -> None:
        """Run two iterations on a tiny cloud (regpipe.kit.warmup), so a timed run compiles nothing."""
        from regpipe.kit.warmup import moved, reference_index, tiny_cloud

        cloud = tiny_cloud()
        target = PointCloud(moved(cloud))
        # every pair kept whatever the user's bound, so the fit and the motion test run too
        short = attrs.evolve(self, max_iterations=2, max_time_s=None, max_correspondence_distance=math.inf,
                             initial_correspondence_distance=math.inf)
        short.register(cloud, target, RigidTransform.identity(), reference_index(target.points))


def _step_arrays(step_r, step_t, name: str) -> tuple[np.ndarray, np.ndarray]:
    """An update's (R, t) as float64 3 x 3 and 3 arrays, or a PluginError naming the registrar."""
    try:
        step_r = np.ascontiguousarray(step_r, dtype=np.float64)
        step_t = np.ascontiguousarray(step_t, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PluginError(f"{name}.update must return a 3 x 3 rotation and 3 translations ({exc})") from None
    if step_r.shape != (3, 3) or step_t.shape != (3,):
        raise PluginError(f"{name}.update must return a 3 x 3 rotation and 3 translations, got shapes "
                          f"{step_r.shape} and {step_t.shape}")
    return step_r, step_t


def check_rows(index: BuiltIndex, rows: np.ndarray, targets: int) -> None:
    """A PluginError naming the index if a row lies outside [-1, targets)."""
    if len(rows) and (rows.min() < -1 or rows.max() >= targets):
        raise PluginError(f"index {index_name(index)} returned rows outside [-1, {targets})")
