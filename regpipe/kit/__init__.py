"""The plugin author's kit: what regpipe's own components are built from, public for everyone's.

regpipe's built-ins use exactly this, and nothing else of regpipe's insides;
so do the adapters under plugins/.  By concern:

- validators (attrs field validators for parameters): :func:`positive`, :func:`non_negative`,
  :func:`positive_or_infinite`, :func:`at_least_one`, :func:`open_unit_interval`, :func:`fraction_below_one`, :func:`point_count`, :func:`seed_value`,
  :func:`thread_count`, and the bounds :data:`MAX_THREADS`, :data:`MAX_SAMPLE_POINTS`.
- indexes: :func:`check_target`, :func:`check_points`, :func:`check_max_distance`,
  :func:`check_hint`, :func:`check_k`, :func:`mark_misses` for an index's author; :func:`nearest` (a checked
  query) and :func:`takes_hint` for its callers.
- alignment: :func:`best_fit_transform` (weighted, closed form), :func:`fit_from_moments`,
  :class:`DegenerateCorrespondences`.
- convergence: :class:`StopReason`, :class:`State` and the rules :class:`RelativeChange`,
  :class:`SmallMotion`, :class:`Cycle`, :class:`MaxIterations`, :class:`TimeBudget`; :func:`rms_motion`.
- the ICP loop: :class:`ICPLoop` (subclass it: override ``weigh``, ``update``, ``match`` or ``prepare``,
  and ``prepared_for`` (rows through :func:`subset_like`) with ``wide_points_field(WIDE_POINTS)`` to pair a
  subset while the bound is wide; ``min_motion_bound_field`` gives a variant its own default of that rule),
  :class:`Pairing` (what ``match`` gets), :class:`Matches` (what it returns), :func:`move_points`.

Surface pieces, imported from their modules: regpipe.kit.normals (PCA normals over
``query_knn`` rows, orientation, plane covariances), regpipe.kit.robust (IRLS weights of
robust kernels), regpipe.kit.features (FPFH descriptors); for compiled index searches,
regpipe.kit.knn (the sorted k-buffer); for compiled ICP sums, regpipe.kit.reduction
(``reduce_pairs``: the walk over the pairs that checks rows, counts broken ones and sums a
per-pair *factor*'s terms, as icp, icp-plane and gicp do; ``sum_pairs`` runs it on threads;
``local_array``: fixed-size scratch on the stack, free per pair; ``upper_to_symmetric``);
for kernels on threads, regpipe.kit.threads (``run_ranges``).

Also in their modules: regpipe.kit.scale (lengths from the data: ``point_spacing``, ``DataScale``; a
component with lengths to choose defines ``scaled(scale)``), regpipe.kit.kdtree (the reference exact index, scipy's), regpipe.kit.surface (the
surface-ICP base: normals, plane matches, Gauss-Newton step), regpipe.kit.warmup (tiny clouds to compile kernels
on); conformance checks for a plugin's tests are in regpipe.testing.
"""

# The names are imported from their modules when first used (PEP 562): a command that needs only the validators
# (the command line's parser) does not load numba or scipy.
_LAZY = {
    **dict.fromkeys(("DegenerateCorrespondences", "best_fit_transform", "fit_from_moments"), "regpipe.kit.alignment"),
    **dict.fromkeys(("CONVERGED_REASONS", "Cycle", "MaxIterations", "RelativeChange", "SmallMotion", "State",
                     "StopReason", "TimeBudget", "rms_motion"), "regpipe.kit.convergence"),
    **dict.fromkeys(("ICPLoop", "MIN_PAIRS", "Matches", "Pairing", "WIDE_POINTS", "check_rows", "move_points",
                     "min_motion_bound_field", "subset_like", "wide_points_field"), "regpipe.kit.icp"),
    **dict.fromkeys(("check_hint", "check_k", "check_max_distance", "check_points", "check_target",
                     "checked_answer", "index_name", "mark_misses", "nearest", "takes_hint"),
                    "regpipe.kit.index_checks"),
    **dict.fromkeys(("MAX_SAMPLE_POINTS", "MAX_THREADS", "at_least_one", "fraction_below_one", "non_negative",
                     "open_unit_interval", "point_count", "positive", "positive_or_infinite", "seed_value",
                     "thread_count"), "regpipe.kit.validators"),
}


def __getattr__(name: str):
    import importlib
    import importlib.util

    module = _LAZY.get(name)
    if module is None:  # a submodule (regpipe.kit.warmup, ...), as an attribute once it is imported
        if name.startswith("_") or importlib.util.find_spec(f"regpipe.kit.{name}") is None:
            raise AttributeError(f"module 'regpipe.kit' has no attribute {name!r}")
        value = importlib.import_module(f"regpipe.kit.{name}")
        globals()[name] = value
        return value
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *_LAZY})


__all__ = [
    "CONVERGED_REASONS", "Cycle", "DegenerateCorrespondences", "ICPLoop", "MAX_SAMPLE_POINTS", "MAX_THREADS",
    "MIN_PAIRS", "Matches", "Pairing", "MaxIterations", "RelativeChange", "SmallMotion", "State", "StopReason", "TimeBudget",
    "WIDE_POINTS",
    "at_least_one", "best_fit_transform", "check_hint", "check_k", "check_max_distance", "check_points",
    "check_rows", "check_target", "checked_answer", "fit_from_moments", "fraction_below_one", "index_name", "mark_misses", "move_points", "nearest",
    "non_negative", "open_unit_interval", "point_count", "positive", "positive_or_infinite", "rms_motion", "seed_value", "takes_hint",
    "min_motion_bound_field", "subset_like", "thread_count", "wide_points_field",
]
