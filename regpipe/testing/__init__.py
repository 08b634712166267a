"""Helpers for testing regpipe plugins: conformance checks, the command line as users run it, test data.

- :mod:`regpipe.testing.checks`: does a component keep its role's contract?  One
  named check per property (:func:`index_checks`, :func:`sampler_checks`,
  :func:`registrar_checks`), all of a role at once (:func:`check_index`,
  :func:`check_sampler`, :func:`check_registrar`), or one test per component and
  check (:func:`parametrize_with_checks`).
- :mod:`regpipe.testing.adapters`: what every plugin distribution's suite checks, written once: subclass
  :class:`~regpipe.testing.adapters.AdapterSuite` as ``Test...`` and name the plugin, its distribution and its
  components, and pytest runs the listing, the role contracts, the index-equivalence test, the CLI runs and the
  broken-library test; with the shared helpers ``plugin_registry``, ``parameter_defaults``, ``bunny``,
  ``moved_pair`` and ``assert_scores_on_half_the_target``.  It needs pytest, so it is imported as
  ``from regpipe.testing.adapters import ...``, not from here.
- :mod:`regpipe.testing.cli`: run ``regpipe`` in a subprocess (:func:`run_cli`,
  :func:`cli`, :func:`run_all`), load one plugin alone (:func:`only_plugin`), break
  its library on purpose (:func:`shadowing`), read ``regpipe plugins --json``
  (:func:`listing`), list what is installed (:func:`installed_components`).
- :mod:`regpipe.testing.fixtures`: a fixed test motion (:func:`rotated`; another per ``seed``), the
  Bunny moved by it for the CLI (:func:`moved_bunny_files`), a result's rotation
  error (:func:`angle_to`), small Bunny clouds (:func:`bunny_subset`,
  :func:`bunny_mesh_subset`).

Everything but the adapter suite is importable from ``regpipe.testing`` itself.  (There, ``cli`` is the
function; its module is ``regpipe.testing.cli`` in ``sys.modules``, and
``from regpipe.testing.cli import ...`` works as usual.)

Plugin test suites import these instead of writing them again::

    from regpipe.testing import only_plugin, parametrize_with_checks, run_cli

    @parametrize_with_checks("sampler", ["my-sampler(n=300)"])
    def test_conformance(component, check):
        check(component)
"""

from regpipe.testing.checks import (
    check_coarse,
    check_coarse_featureless_input,
    check_coarse_iterations_and_history,
    check_coarse_recovers_large_rotations,
    check_coarse_seeded,
    check_index,
    check_index_bad_input,
    check_index_build_leaves_index_unchanged,
    check_index_distance_bound,
    check_index_dtypes_and_shapes,
    check_index_exact_nearest,
    check_index_good_hint,
    check_index_knn_bad_input,
    check_index_knn_distance_bound,
    check_index_knn_exact,
    check_index_neighbourhoods,
    check_index_query_takes_hint,
    check_index_wrong_hint,
    check_registrar,
    check_registrar_degenerate_clouds,
    check_registrar_fitness_and_stop_reason,
    check_registrar_history_matches_result,
    check_registrar_history_order,
    check_registrar_history_records,
    check_registrar_recovers_motion,
    check_registrar_result_type,
    check_sampler,
    check_sampler_deterministic,
    check_sampler_leaves_input_unchanged,
    check_sampler_non_empty,
    check_sampler_points_in_bounds,
    check_sampler_returns_new_object,
    check_sampler_returns_point_cloud,
    coarse_checks,
    describe,
    index_checks,
    parametrize_with_checks,
    registrar_checks,
    sampler_checks,
)
from regpipe.testing.cli import Command, cli, installed_components, listing, only_plugin, run_all, run_cli, shadowing
from regpipe.testing.fixtures import angle_to, bunny_mesh_subset, bunny_subset, moved_bunny_files, rotated

__all__ = [
    "Command", "angle_to", "bunny_mesh_subset", "bunny_subset", "check_coarse", "check_coarse_featureless_input",
    "check_coarse_iterations_and_history", "check_coarse_recovers_large_rotations", "check_coarse_seeded",
    "coarse_checks", "check_index", "check_index_bad_input",
    "check_index_build_leaves_index_unchanged", "check_index_distance_bound", "check_index_dtypes_and_shapes",
    "check_index_exact_nearest", "check_index_good_hint", "check_index_knn_bad_input", "check_index_knn_distance_bound",
    "check_index_knn_exact", "check_index_neighbourhoods", "check_index_query_takes_hint", "check_index_wrong_hint",
    "check_registrar", "check_registrar_degenerate_clouds", "check_registrar_fitness_and_stop_reason",
    "check_registrar_history_matches_result", "check_registrar_history_order", "check_registrar_history_records",
    "check_registrar_recovers_motion", "check_registrar_result_type", "check_sampler", "check_sampler_deterministic",
    "check_sampler_leaves_input_unchanged", "check_sampler_non_empty", "check_sampler_points_in_bounds",
    "check_sampler_returns_new_object", "check_sampler_returns_point_cloud", "cli", "describe", "index_checks",
    "installed_components", "listing", "moved_bunny_files", "only_plugin", "parametrize_with_checks",
    "registrar_checks", "rotated", "run_all", "run_cli", "sampler_checks", "shadowing",
]
