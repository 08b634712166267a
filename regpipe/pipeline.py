"""Pipeline: sample both clouds, build the index on the target, register, score."""

from __future__ import annotations

import time
from typing import Any

import attrs
import numpy as np

from regpipe.cloud import PointCloud
from regpipe.defaults import DEFAULT_INDEX, DEFAULT_REGISTRAR, DEFAULT_SAMPLER
from regpipe.errors import InputError, PluginError, one_line
from regpipe.metrics import PoseError, pose_error
from regpipe.plugin_calls import GuardedIndex, is_own, run_plugin
from regpipe.protocols import NeighborIndex, Registrar, Sampler
from regpipe.registry import Registry, default_registry
from regpipe.result import RegistrationResult, finite_or_none, json_safe
from regpipe.transform import RigidTransform
from regpipe.kit.index_checks import nearest, takes_hint
from regpipe.kit.kdtree import KDTreeIndex
from regpipe.kit.scale import BOUND_SPACINGS, DataScale, chosen_values, scaled
from regpipe.kit.warmup import warm_up


#: What a pipeline is made of when a part is not named: the fastest exact index (docs/indexes.md) and
#: point-to-plane ICP, which with lengths from the data registers the real pairs of docs/registrars.md where
#: point-to-point lags (sparse or partial scans).


def _non_negative_seconds(instance, attribute, value) -> None:
    if value is not None and not (isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0):
        raise InputError(f"timings.{attribute.name} must be a number >= 0 or None, got {value!r}")


def _seconds():
    """A stage's seconds: None when not measured (a non-finite value is not a measurement)."""
    return attrs.field(default=None, converter=finite_or_none, validator=_non_negative_seconds)


@attrs.frozen
class Timings:
    """Wall-clock seconds per stage.

    ``total_s`` is sample + index + scale + coarse + register (``scale_s``:
    measuring the point spacing, regpipe.kit.scale; ``coarse_s``: the coarse
    stage, None without one; ``register_s`` is the fine registrar's).  ``warmup_s``, outside it, is
    what warming the components up cost before the timed stages (compiling
    kernels on a process's first run; 0.0 once warm): see regpipe.kit.warmup.
    None: not measured (a task that failed or timed out has only its
    ``total_s``; records from before warm-ups were timed have no ``warmup_s``).
    """

    sample_s: float | None = _seconds()
    index_build_s: float | None = _seconds()
    register_s: float | None = _seconds()
    total_s: float | None = _seconds()
    warmup_s: float | None = _seconds()
    coarse_s: float | None = _seconds()
    scale_s: float | None = _seconds()


@attrs.frozen
class Chosen:
    """What a run chose from the data: the clouds' scale, and each stage's parameters set from it.

    ``registrar`` and ``coarse`` map a parameter's name to the value the stage's ``scaled`` gave it
    (regpipe.kit.scale); parameters given explicitly are not in them.
    """

    scale: DataScale
    registrar: dict[str, Any] = attrs.field(factory=dict)
    coarse: dict[str, Any] = attrs.field(factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON data; a length chosen as inf (clouds with no extent: no bound) is null."""
        return json_safe({**attrs.asdict(self.scale), "registrar": dict(self.registrar), "coarse": dict(self.coarse)})


@attrs.frozen
class Score:
    """Fitness and rmse of an estimate as the pipeline measures them, the same way for every registrar.

    ``fitness`` is the fraction of the (sampled) source points whose nearest target point lies within
    ``bound``, ``inlier_rmse`` the RMS distance over those.  ``bound`` is the fine registrar's own
    correspondence bound where it has a finite one, else (``derived``) BOUND_SPACINGS point spacings: with no
    bound every point "pairs", and a registration 160 degrees off would score fitness 1.
    """

    fitness: float
    inlier_rmse: float
    bound: float
    derived: bool
@attrs.frozen
class RunReport:
    """Everything one run produced; errors are None without ground truth, ``coarse*`` None without a coarse stage."""

    result: RegistrationResult
    timings: Timings
    source_points: int  # after sampling
    target_points: int
    error: PoseError | None
    history_errors: tuple[PoseError, ...] | None
    coarse: RegistrationResult | None = None  # the coarse stage's estimate, where the fine registrar started
    coarse_error: PoseError | None = None
    chosen: Chosen | None = None  # the scale and the parameters chosen from it (None: nothing measured)
    score: Score | None = None  # fitness and rmse within a bound, measured by the pipeline

    def history_rows(self) -> list[dict[str, Any]]:
        """The fine registrar's history joined with its errors: one plain dict per iteration (iteration 0 the
        start) with ``iteration, elapsed_s, rmse, fitness, correspondences, transform`` (4 x 4 lists) and, with
        ground truth, ``rotation_error_deg, translation_error, translation_error_rel`` (None without): ready for
        plotting, a CSV writer or ``pandas.DataFrame(rows)``."""
        errors = self.history_errors or (None,) * len(self.result.history)
        return [{"iteration": state.iteration, "elapsed_s": state.elapsed_s, "rmse": state.rmse,
                 "fitness": state.fitness, "correspondences": state.correspondences,
                 "transform": state.transform.tolist(),
                 "rotation_error_deg": None if error is None else error.rotation_deg,
                 "translation_error": None if error is None else error.translation,
                 "translation_error_rel": None if error is None else error.translation_rel}
                for state, error in zip(self.result.history, errors)]


@attrs.define(init=False)
class Pipeline:
    """A sampler (and optionally a different one for the target), an index, optionally a coarse stage, a registrar.

    The coarse stage is a registrar too, one that need not start near the
    answer (``fpfh-ransac``, ``open3d-fpfh-ransac``, ...): the fine registrar
    starts from its estimate instead of ``initial``.

    Each part is a spec (``"voxel(size=0.002)"``, a mapping; ``"DIST:NAME"``
    where two distributions provide a name) or a ready object with the
    protocol's methods.  Specs are resolved when the pipeline is made, so a
    misspelt name fails before any data is read.  The index is configured
    once; each run builds it on its target (``index.build`` returns the built
    index and leaves the configured one as it was).
    """

    sampler: Sampler
    target_sampler: Sampler
    index: NeighborIndex | None
    registrar: Registrar
    coarse: Registrar | None

    def __init__(
        self,
        sampler: Any = DEFAULT_SAMPLER,
        target_sampler: Any = None,
        index: Any = DEFAULT_INDEX,
        registrar: Any = DEFAULT_REGISTRAR,
        *,
        coarse: Any = None,
        registry: Registry | None = None,
    ) -> None:
        registry = registry or default_registry()
        self.sampler = registry.resolve("sampler", sampler, where="sampler")
        self.target_sampler = (
            self.sampler if target_sampler is None else registry.resolve("sampler", target_sampler, where="target_sampler")
        )
        self.registrar = registry.resolve("registrar", registrar, where="registrar")
        self.coarse = None if coarse is None else registry.resolve("registrar", coarse, where="coarse")
        self.index = registry.resolve("index", index, where="index")

    @property
    def _stages(self) -> list[Registrar]:
        return [r for r in (self.coarse, self.registrar) if r is not None]

    def _uses_index(self) -> bool:
        return any(getattr(r, "uses_index", True) for r in self._stages)

    def warm_up(self) -> float:
        """Compile what the first run would (once per process); the seconds spent, 0.0 when already warm."""
        parts = [self.sampler, self.target_sampler, *self._stages]
        if self._uses_index():
            parts.append(self.index)
        return warm_up(*parts)

    def run(
        self,
        source: PointCloud,
        target: PointCloud,
        initial: RigidTransform | None = None,
        ground_truth: RigidTransform | None = None,
        *,
        seed: int | np.random.SeedSequence | None = 0,
    ) -> RunReport:
        """Register ``source`` onto ``target``; ground truth maps source into the target frame.

        Clouds are PointClouds or N x 3 (N x 6 with normals) arrays; ``initial`` and ``ground_truth`` are
        RigidTransforms or 4 x 4 matrices.
        """
        source, target = PointCloud.of(source, "source"), PointCloud.of(target, "target")
        initial = RigidTransform.identity() if initial is None else RigidTransform.of(initial, "initial")
        if ground_truth is not None:
            ground_truth = RigidTransform.of(ground_truth, "ground_truth")
        if not (seed is None or isinstance(seed, np.random.SeedSequence)
                or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0)):
            raise InputError(f"seed: expected None or an integer >= 0, got {seed!r}")
        source_rng, target_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))

        warmup_s = self.warm_up()  # never inside a timed stage
        t0 = time.perf_counter()
        sampled_source = _checked_sample(self.sampler, source, source_rng, "sampler")
        sampled_target = _checked_sample(self.target_sampler, target, target_rng, "target_sampler")
        t1 = time.perf_counter()
        index, t2 = None, t1  # no stage searches with an index: none is built, and its time is 0
        if self._uses_index():
            index = _checked_build(self.index, sampled_target.points)
            t2 = time.perf_counter()
        # with no index of the pipeline's, one k-d tree of the target serves the spacing and the score
        searched = index if index is not None else KDTreeIndex().build(sampled_target.points)
        from regpipe.builtins.indexes.warm_kdtree import built_tree  # the source's own tree, for its spacing

        scale = DataScale.measure(sampled_source, sampled_target, searched, built_tree(sampled_source.points))
        coarse_stage, registrar = (None if self.coarse is None else scaled(self.coarse, scale)), scaled(self.registrar, scale)
        chosen = Chosen(scale, chosen_values(self.registrar, registrar), chosen_values(self.coarse, coarse_stage))
        t_scale = time.perf_counter()
        coarse, t_coarse = None, t_scale  # the stages' times add up to total_s exactly
        if coarse_stage is not None:
            coarse = run_plugin("coarse", coarse_stage, coarse_stage.register, sampled_source, sampled_target, initial,
                                _index_for(coarse_stage, index))
            _check_result(coarse_stage, coarse)
            initial = coarse.transform
            t_coarse = time.perf_counter()
        result = run_plugin("registrar", registrar, registrar.register, sampled_source, sampled_target, initial,
                            _index_for(registrar, index))
        t3 = time.perf_counter()
        _check_result(registrar, result)
        score = _score(result.transform, sampled_source, searched, registrar, scale)
        error = history_errors = coarse_error = None
        if ground_truth is not None:
            scale, centre = target.diagonal, source.points.mean(axis=0)
            error = pose_error(result.transform, ground_truth, scale, centre)
            history_errors = tuple(pose_error(h.transform, ground_truth, scale, centre) for h in result.history)
            if coarse is not None:
                coarse_error = pose_error(coarse.transform, ground_truth, scale, centre)
        timings = Timings(t1 - t0, t2 - t1, t3 - t_coarse, t3 - t0, warmup_s,
                          coarse_s=None if coarse is None else t_coarse - t_scale, scale_s=t_scale - t2)
        return RunReport(
            result=result,
            timings=timings,
            source_points=len(sampled_source),
            target_points=len(sampled_target),
            error=error,
            history_errors=history_errors,
            coarse=coarse,
            coarse_error=coarse_error,
            chosen=chosen,
            score=score,
        )


def _score(transform: RigidTransform, source: PointCloud, index, registrar: Registrar, scale: DataScale) -> Score:
    """The estimate's fitness and rmse within the registrar's finite bound, else the data's (see Score); ``index``
    is built on the target."""
    own = getattr(registrar, "max_correspondence_distance", None)
    derived = not (isinstance(own, (int, float)) and not isinstance(own, bool) and 0 < own < float("inf"))
    bound = scale.length(BOUND_SPACINGS) if derived else float(own)
    distances, _ = nearest(index, transform.apply(source.points), bound)
    close = np.isfinite(distances)
    rmse = float(np.sqrt(np.mean(distances[close] ** 2))) if close.any() else 0.0
    return Score(float(close.mean()), rmse, bound, derived)


def _checked_build(index: NeighborIndex, points: np.ndarray):
    """The built index (a plugin's under a GuardedIndex); a PluginError naming it when its ``query`` takes no
    ``hint`` (the protocol says it must)."""
    built = run_plugin("index", index, index.build, points)
    query = getattr(built, "query", None)
    if not callable(query) or not takes_hint(query):
        raise PluginError(f"index {type(index).__name__} (from {type(index).__module__}) built a "
                          f"{type(built).__name__} whose query takes no `hint`: the NeighborIndex protocol asks for "
                          "query(points, max_distance=None, hint=None) (a hint it may ignore); this is a bug in its plugin")
    return built if is_own(index) else GuardedIndex(built, index)


def _index_for(registrar: Registrar, index):
    return index if getattr(registrar, "uses_index", True) else None


def _check_result(registrar: Registrar, result: Any) -> None:
    """Re-check what a registrar returned; a PluginError naming it (its plugin's bug, not the user's input).

    RegistrationResult and RigidTransform validate when made, but plugin code
    can get around that (``object.__setattr__`` on the frozen instances,
    ``object.__new__``), and a scaled or NaN transform would then be reported
    as an estimate: so the validators run again on the values as they are now.
    """
    cls = type(registrar)
    if not isinstance(result, RegistrationResult):
        raise PluginError(f"registrar {cls.__name__} returned a {type(result).__name__}, not a RegistrationResult")
    where = "result"
    # regpipe's own registrars build their history from poses they checked (regpipe.kit.icp): the estimate is
    # checked again, their history is not
    checked = (result,) if is_own(registrar) else (result, *result.history)
    try:
        for i, item in enumerate(checked):
            where = "result" if i == 0 else f"history[{i - 1}]"
            attrs.validate(item)  # fitness in [0, 1], rmse finite >= 0, the types
            RigidTransform(item.transform.matrix)  # finite and rigid, on the matrix as it is stored
    except (InputError, TypeError, ValueError, AttributeError) as exc:
        raise PluginError(f"registrar {cls.__name__} (from {cls.__module__}) returned an invalid {where}: "
                          f"{one_line(exc)}; this is a bug in its plugin") from None


def _checked_sample(sampler: Sampler, cloud: PointCloud, rng: np.random.Generator, role: str) -> PointCloud:
    out = run_plugin(role, sampler, sampler.sample, cloud, rng)
    if not isinstance(out, PointCloud):
        raise PluginError(f"{role} {type(sampler).__name__} returned a {type(out).__name__}, not a PointCloud")
    if not len(out):
        raise InputError(f"{role} {type(sampler).__name__} returned an empty cloud from {len(cloud)} points")
    return out


def align(source, target, *, coarse: Any = None, initial=None, ground_truth=None, sampler: Any = DEFAULT_SAMPLER,
          index: Any = DEFAULT_INDEX, registrar: Any = DEFAULT_REGISTRAR, seed: int | None = 0,
          registry: Registry | None = None) -> RunReport:
    """Register ``source`` onto ``target`` in one call: the default pipeline, or the parts given.

    Clouds are PointClouds or N x 3 (N x 6 with normals) arrays; ``initial`` and ``ground_truth`` are
    RigidTransforms or 4 x 4 matrices; each part a spec or a component object, as for :class:`Pipeline`.
    ``coarse``: a global stage (``"fpfh-gnc"``) for clouds that do not start near each other.  Returns the
    RunReport: ``.result.transform`` the estimate, ``.timings``, ``.error`` with ground truth, and
    ``.history_rows()`` for plotting.
    """
    pipeline = Pipeline(sampler, None, index, registrar, coarse=coarse, registry=registry)
    return pipeline.run(source, target, initial=initial, ground_truth=ground_truth, seed=seed)
