"""regpipe.kit: the public building blocks, and the rule that plugins use nothing else of regpipe's insides."""

import ast
from pathlib import Path

import math

import attrs
import numpy as np
import pytest

import regpipe
from regpipe import PointCloud, RigidTransform, kit
from regpipe.errors import InputError, PluginError

from regpipe.testing import rotated

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path):
    """(module, names) of every import in a Python file."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, []


def _plugin_sources():
    for folder in ("plugins", "examples"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if "build" not in path.parts and ".egg-info" not in str(path):
                yield path


def test_plugins_and_examples_use_only_the_public_api():
    offences = []
    for path in _plugin_sources():
        for module, names in _imports(path):
            parts = module.split(".")
            if parts[0] != "regpipe":
                continue
            private = [p for p in parts[1:] if p.startswith("_")] + [n for n in names if n.startswith("_")]
            if "builtins" in parts or private:
                offences.append(f"{path.relative_to(ROOT)}: {module} {names}")
    assert not offences, "\n".join(offences)
    assert any(True for _ in _plugin_sources())  # the scan saw files


def test_builtins_use_the_kit_not_private_copies():
    for path in sorted((ROOT / "regpipe" / "builtins").glob("*.py")):
        for module, _ in _imports(path):
            assert module not in ("regpipe.alignment", "regpipe.builtins.convergence", "regpipe.builtins._validators",
                                  "regpipe.builtins._index_checks"), f"{path.name} imports {module}"


def test_every_public_name_is_exported():
    assert sorted(kit.__all__) == sorted(set(kit.__all__))
    for name in kit.__all__:
        assert getattr(kit, name) is not None
        assert name in kit.__doc__ or name.isupper() or name in ("check_rows", "checked_answer", "takes_hint",
                                                                 "MIN_PAIRS", "CONVERGED_REASONS",
                                                                 "index_name", "Pairing"), name


# stop reasons and rules ------------------------------------------------------------------------------------
def test_stop_reasons_are_strings_that_know_whether_they_mean_convergence():
    assert kit.StopReason.SMALL_MOTION == "small-motion" and str(kit.StopReason.SMALL_MOTION) == "small-motion"
    assert {r for r in kit.StopReason if r.converged} == {kit.StopReason.RELATIVE_CHANGE, kit.StopReason.SMALL_MOTION,
                                                          kit.StopReason.CYCLE}
    state = kit.State(3, rmse=1.0, fitness=0.5, motion=0.0, elapsed=2.0)
    assert kit.Cycle(1e-9)(state, state) is None  # no pose two updates back yet (returned = inf)
    back = kit.State(4, rmse=1.1, fitness=0.5, motion=0.3, elapsed=2.1, returned=1e-17)
    assert kit.Cycle(1e-9)(state, back) is kit.StopReason.CYCLE and kit.Cycle(0.0)(state, back) is None
    assert kit.MaxIterations(3)(state, state) is kit.StopReason.MAX_ITERATIONS
    assert kit.TimeBudget(2.0)(state, state) is kit.StopReason.TIME_BUDGET
    assert kit.SmallMotion(0.0)(state, state) is None  # 0 turns it off
    assert kit.RelativeChange(1e-6, 1e-6)(state, state) is kit.StopReason.RELATIVE_CHANGE


# closed-form fit -----------------------------------------------------------------------------------------------
def test_weighted_fit_ignores_zero_weight_pairs_and_matches_the_unweighted_fit_on_the_rest():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(50, 3))
    truth = RigidTransform.from_rotvec([0.2, -0.1, 0.4], [1.0, 2.0, -0.5])
    target = truth.apply(source)
    target[:10] += rng.normal(size=(10, 3)) * 5  # ten wrong pairs
    weights = np.r_[np.zeros(10), np.ones(40)]
    r, t = kit.best_fit_transform(source, target, weights)
    np.testing.assert_allclose(r, truth.rotation, atol=1e-12)
    np.testing.assert_allclose(t, truth.translation, atol=1e-12)
    r2, t2 = kit.best_fit_transform(source[10:], target[10:])
    np.testing.assert_allclose(r, r2, atol=1e-12)
    # weights are relative: doubling every one changes nothing
    r3, _ = kit.best_fit_transform(source, target, 2 * weights)
    np.testing.assert_allclose(r, r3, atol=1e-12)


def test_weighted_fit_refuses_bad_weights_and_too_few_pairs():
    points = np.random.default_rng(2).normal(size=(6, 3))
    with pytest.raises(ValueError, match="weights"):
        kit.best_fit_transform(points, points, np.full(6, -1.0))
    with pytest.raises(ValueError, match="weights"):
        kit.best_fit_transform(points, points, np.full(6, np.nan))
    with pytest.raises(kit.DegenerateCorrespondences, match="2 correspondences"):
        kit.best_fit_transform(points, points, np.r_[1.0, 1.0, np.zeros(4)])


# index helpers -------------------------------------------------------------------------------------------------
class HintlessBuilt:
    def query(self, points, max_distance=None):
        return np.zeros(len(points)), np.zeros(len(points), np.int64)


def test_takes_hint_tells_a_query_with_the_keyword_from_one_without():
    assert not kit.takes_hint(HintlessBuilt().query)
    assert kit.takes_hint(regpipe.create("index", "kdtree").build(np.eye(3)).query)
    assert kit.takes_hint(lambda points, max_distance=None, **options: None)  # **kwargs takes it too


def test_nearest_names_an_index_that_breaks_its_contract():
    class Short:
        def query(self, points, max_distance=None, hint=None):
            return np.zeros(1), np.zeros(1, np.int64)

    class Floats:
        def query(self, points, max_distance=None, hint=None):
            return np.zeros(len(points)), np.zeros(len(points))

    with pytest.raises(PluginError, match="index Short answered 4 queries with arrays of shapes"):
        kit.nearest(Short(), np.zeros((4, 3)))
    with pytest.raises(PluginError, match="index Floats returned dtypes float64 and float64"):
        kit.nearest(Floats(), np.zeros((4, 3)))


def test_argument_checks():
    assert kit.check_max_distance(None) == np.inf
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="max_distance"):
            kit.check_max_distance(bad)
    with pytest.raises(InputError, match="the target has no points"):
        kit.check_target(np.zeros((0, 3)), "mine build")
    with pytest.raises(InputError, match="hint: indices must lie in"):
        kit.check_hint(np.array([5]), 1, 3)
    distances, rows = kit.mark_misses(np.array([0.1, 2.0]), np.array([3, 4]), 1.0)
    assert distances[1] == np.inf and rows.tolist() == [3, -1]


# the ICP loop ------------------------------------------------------------------------------------------------
@attrs.frozen(kw_only=True)
class HalfWeights(kit.ICPLoop):
    """Weighs every pair 0.5: the fit is the same as with weight 1."""

    def weigh(self, matches):
        return np.full(len(matches.rows), 0.5)


@attrs.frozen(kw_only=True)
class RejectAll(kit.ICPLoop):
    def weigh(self, matches):
        return np.zeros(len(matches.rows))


@attrs.frozen(kw_only=True)
class BadWeights(kit.ICPLoop):
    def weigh(self, matches):
        return np.full(len(matches.rows), 2.0)


@pytest.fixture(scope="module")
def pair(bunny):
    source = bunny.select(np.arange(0, len(bunny), 9))
    truth = rotated(10.0, 0.02, bunny.diagonal, seed=1)
    return source, source.transformed(truth), truth


def test_the_generic_loop_agrees_with_the_builtin_icp(pair):
    source, target, truth = pair
    built = regpipe.create("index", "kdtree").build(target.points)
    fast = regpipe.create("registrar", "icp(max_iterations=15, relative_rmse=0, relative_fitness=0, min_motion_rel=0)")
    generic = HalfWeights(max_iterations=15, relative_rmse=0, relative_fitness=0, min_motion_rel=0)
    a = fast.register(source, target, RigidTransform.identity(), built)
    b = generic.register(source, target, RigidTransform.identity(), built)
    assert a.stop_reason == b.stop_reason == "max-iterations" and a.iterations == b.iterations == 15
    np.testing.assert_allclose(a.transform.matrix, b.transform.matrix, atol=1e-9)
    for x, y in zip(a.history, b.history):
        assert x.correspondences == y.correspondences
        assert x.rmse == pytest.approx(y.rmse, rel=1e-9, abs=1e-15)
    assert (b.transform @ truth.inverse()).angle_deg < 1.0


def test_the_loop_stops_with_a_reason_when_every_pair_is_rejected(pair):
    source, target, _ = pair
    result = RejectAll().register(source, target, RigidTransform.identity(),
                                  regpipe.create("index", "kdtree").build(target.points))
    assert result.stop_reason == "too-few-correspondences" and not result.converged
    assert result.fitness == 0.0 and result.iterations == 0 and "0 correspondences" in result.notes


def test_the_loop_refuses_weights_outside_0_1(pair):
    source, target, _ = pair
    with pytest.raises(PluginError, match=r"BadWeights.weigh must return \d+ weights in \[0, 1\]"):
        BadWeights().register(source, target, RigidTransform.identity(),
                              regpipe.create("index", "kdtree").build(target.points))


def test_the_loop_called_without_an_index_builds_a_kdtree(pair):
    source, target, _ = pair
    own = HalfWeights().register(source, target, RigidTransform.identity(), None)
    given = HalfWeights().register(source, target, RigidTransform.identity(),
                                   regpipe.create("index", "kdtree").build(target.points))
    np.testing.assert_array_equal(own.transform.matrix, given.transform.matrix)


def test_the_loop_warms_up_on_its_own():
    HalfWeights(max_iterations=3).warm_up()  # no index given: the kit brings one


def test_a_variant_declares_its_parameters_through_the_base_fields():
    component = regpipe.Component("registrar", "half", HalfWeights)
    params = {p.name: p for p in component.params}
    assert params["max_iterations"].default == 30 and params["max_iterations"].doc == "iteration limit"
    assert set(params) == {"max_correspondence_distance", "initial_correspondence_distance",
                           "correspondence_spacings", "initial_correspondence_rel", "max_iterations", "relative_rmse",
                           "relative_fitness", "min_motion_rel", "min_motion_bound", "max_time_s", "wide_points"}


def test_collinear_pairs_stop_the_loop_as_degenerate():
    line = PointCloud(np.outer(np.linspace(0.0, 1.0, 30), [1.0, 2.0, 3.0]))
    result = HalfWeights().register(line, line, RigidTransform.identity(),
                                    regpipe.create("index", "kdtree").build(line.points))
    assert result.stop_reason == "degenerate-correspondences" and "collinear" in result.notes


def test_a_two_pose_cycle_stops_as_a_cycle_not_at_the_iteration_limit(pair):
    source, target, _ = pair
    built = regpipe.create("index", "kdtree").build(target.points)
    steps = iter([0.05, -0.05] * 50)

    @attrs.frozen(kw_only=True)
    class Alternating(kit.ICPLoop):
        def update(self, matches):
            return RigidTransform.from_rotvec([0.0, 0.0, next(steps)]).rotation, np.zeros(3)

    # a fixed bound: a shrinking one would change the pairs under the cycle
    result = Alternating(max_iterations=100, max_correspondence_distance=math.inf).register(
        source, target, RigidTransform.identity(), built)
    assert result.stop_reason == "cycle" and result.converged and result.iterations == 2
    poses = [h.transform.matrix for h in result.history]
    np.testing.assert_allclose(poses[2], poses[0], atol=1e-12)  # back where it was two updates before
    off = Alternating(max_iterations=6, min_motion_rel=0, max_correspondence_distance=math.inf).register(source, target, RigidTransform.identity(), built)
    assert off.stop_reason == "max-iterations"  # 0 turns it off, with small-motion


def test_a_cycle_counts_as_settled_within_the_small_motion_threshold(pair):
    """Two updates that bring the points back within what min_motion_bound calls no motion are a cycle, though
    not back exactly: pairs flipping between two sets land a hair apart each round."""
    source, target, _ = pair
    built = regpipe.create("index", "kdtree").build(target.points)
    far = 10.0 * target.diagonal  # a fixed bound that keeps every pair

    @attrs.frozen(kw_only=True)
    class NearlyAlternating(kit.ICPLoop):
        def update(self, matches):
            turn = 0.05 if len(self.taken) % 2 == 0 else -0.05 + 1e-7  # back within ~1e-7 rad of two poses before
            self.taken.append(turn)
            return RigidTransform.from_rotvec([0.0, 0.0, turn]).rotation, np.zeros(3)

        taken: list = attrs.field(factory=list)

    common = dict(max_iterations=12, max_correspondence_distance=far)
    settled = NearlyAlternating(min_motion_bound=1e-3, **common).register(source, target, RigidTransform.identity(),
                                                                          built)
    assert settled.stop_reason == "cycle" and settled.iterations == 2
    exact_only = NearlyAlternating(min_motion_bound=0.0, **common).register(source, target,
                                                                            RigidTransform.identity(), built)
    assert exact_only.stop_reason == "max-iterations"  # 1e-7 rad is more than 1e-9 x the diagonal


@pytest.mark.parametrize("step, message", [
    (lambda: (np.diag([1.0, 1.0, 1.1]), np.zeros(3)), r"Scaling\.update returned a step whose rotation is not a rotation"),
    (lambda: (np.diag([1.0, 1.0, -1.0]), np.zeros(3)), r"not a rotation .*a reflection"),
    (lambda: (np.eye(3), np.array([0.0, np.nan, 0.0])), r"not a rotation .*not finite"),
    (lambda: (np.eye(4), np.zeros(3)), r"Scaling\.update must return a 3 x 3 rotation and 3 translations, got shapes "
                                       r"\(4, 4\) and \(3,\)"),
    (lambda: ("turn", np.zeros(3)), r"Scaling\.update must return a 3 x 3 rotation"),
])
def test_an_update_that_is_not_a_rigid_step_is_the_registrars_error(pair, step, message):
    """The loop composes poses itself and records them unchecked: so it checks each step, and names the variant."""
    source, target, _ = pair

    @attrs.frozen(kw_only=True)
    class Scaling(kit.ICPLoop):
        def update(self, matches):
            return step()

    with pytest.raises(PluginError, match=message):
        Scaling(max_correspondence_distance=math.inf).register(source, target, RigidTransform.identity(),
                                                                regpipe.create("index", "kdtree").build(target.points))


def test_the_loops_history_poses_are_rigid_and_read_only(pair):
    source, target, _ = pair
    result = regpipe.create("registrar", "icp(max_iterations=5)").register(source, target)
    for record in result.history:
        matrix = record.transform.matrix
        assert not matrix.flags.writeable
        np.testing.assert_allclose(matrix[:3, :3].T @ matrix[:3, :3], np.eye(3), atol=1e-12)
        np.testing.assert_array_equal(RigidTransform(matrix).matrix, matrix)  # the checked constructor agrees


@pytest.mark.slow  # real scans
def test_icp_plane_on_real_scans_stops_on_its_cycle():
    """bun000 -> bun270 from bun.conf at 3 mm: the pairs flip between two sets (the rmse alternates by 0.04 um) and
    the loop ran to its limit; now it stops there, with the same estimate."""
    source = regpipe.datasets.load("stanford-bunny-scans/bun000")
    target = regpipe.datasets.load("stanford-bunny-scans/bun270")
    truth = regpipe.datasets.relative_pose("bun000", "bun270")
    built = regpipe.create("index", "kdtree").build(target.points)
    spec = ("icp-plane(max_correspondence_distance=0.003, max_iterations=100, normal_radius=inf, "  # the 20 nearest
            "min_motion_bound=0)")  # the cycle is what is tested: not stopped first by its small steps
    result = regpipe.create("registrar", spec).register(source, target, truth, built)
    assert result.stop_reason == "cycle" and result.iterations < 40
    # with the default min_motion_bound the steps of the cycle are small enough to stop on, sooner, at the same place
    sooner = regpipe.create("registrar", spec.replace(", min_motion_bound=0", "")).register(source, target, truth,
                                                                                            built)
    assert sooner.stop_reason == "small-motion" and sooner.iterations < result.iterations
    gap = regpipe.metrics.pose_error(sooner.transform, result.transform, target.diagonal, source.points.mean(axis=0))
    assert gap.rotation_deg < 0.01 and gap.translation_rel < 1e-4
    no_cycle = regpipe.create("registrar", spec.replace(")", ", min_motion_rel=0)"))
    longer = no_cycle.register(source, target, truth, built)
    assert longer.stop_reason == "max-iterations" and longer.iterations == 100
    # both end on one of the cycle's two poses
    gap = regpipe.metrics.pose_error(result.transform, longer.transform, target.diagonal, source.points.mean(axis=0))
    assert gap.rotation_deg < 0.05 and gap.translation_rel < 1e-3


@pytest.mark.parametrize("spec", ["icp", "icp-plane", "gicp"])
def test_a_wide_bound_pairs_a_strided_subset_and_the_end_bound_every_point(bunny, spec):
    """wide_points: the iterations at a bound wider than the end one pair about that many source points (a strided
    subset: the same every run), those at the end bound all of them; the estimate is the full one's."""
    source = bunny  # 35,947 points
    truth = rotated(10.0, 0.02, bunny.diagonal, seed=1)
    target = source.transformed(truth)
    built = regpipe.create("index", "warm-kdtree").build(target.points)
    subset = regpipe.create("registrar", f"{spec}(wide_points=2000)")
    every = regpipe.create("registrar", f"{spec}(wide_points=0)")
    fast, full = subset.register(source, target, index=built), every.register(source, target, index=built)
    assert "shrunk" in fast.notes  # it started wide
    counts = [h.correspondences for h in fast.history]
    assert max(counts[:2]) <= 2000 < max(counts)  # the first iterations on the subset, the last on every point
    assert counts[-1] > 30_000 and fast.history[-1].fitness == pytest.approx(counts[-1] / len(source))
    for result in (fast, full):
        error = regpipe.metrics.pose_error(result.transform, truth, target.diagonal, source.points.mean(axis=0))
        assert error.rotation_deg < 0.01 and error.translation_rel < 1e-4
    again = subset.register(source, target, index=built)
    np.testing.assert_array_equal(again.transform.matrix, fast.transform.matrix)  # a strided subset: no randomness


@pytest.mark.parametrize("value", [-1, True, 2.5, "10"])
def test_wide_points_is_a_count(value):
    with pytest.raises(regpipe.errors.SpecError, match="wide_points"):
        regpipe.create("registrar", f"icp-plane(wide_points={value!r})")
