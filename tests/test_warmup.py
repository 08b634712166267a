"""Warm-up: after a pipeline's warm-up, its timed run compiles nothing."""

import concurrent.futures
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import regpipe
from regpipe.kit import warmup
from regpipe.record import RunRecord

# Every built-in numba component, in the combinations and on the inputs a pipeline gives it.
CASES = [
    ("identity", "warm-kdtree", "icp(max_iterations=5)"),
    ("surface(n=60000)", "warm-kdtree", "icp(max_iterations=3)"),  # a larger cloud than the others
    ("random(n=2000)", "warm-kdtree", "icp(max_iterations=5, max_correspondence_distance=0.01)"),
    ("voxel(size=0.004)", "delaunay", "icp(max_iterations=5)"),
    ("random(n=1500)", "brute", "icp(max_iterations=3, max_correspondence_distance=0.01)"),
    ("surface(n=3000)", "kdtree", "icp(max_iterations=3)"),
    ("lloyd(n=2000)", "kdtree", "icp(max_iterations=3)"),
    ("lloyd(n=1500, projection='snap', init='voxel', weighting='points')", "kdtree", "icp(max_iterations=3)"),
    ("lloyd(n=1500, projection='none', init='random', from_faces=False)", "kdtree", "icp(max_iterations=3)"),
    ("identity", "warm-kdtree", "icp-plane(max_iterations=5)"),
    ("voxel(size=0.004)", "delaunay", "icp-plane(max_iterations=3, kernel='tukey', kernel_scale=0.01)"),
    ("random(n=2000)", "warm-kdtree", "gicp(max_iterations=5, max_correspondence_distance=0.01)"),
    ("identity", "brute", "gicp(max_iterations=3, kernel='huber', kernel_scale=0.005)"),
]

SCRIPT = textwrap.dedent("""
    import json, sys
    import numba, numpy as np, regpipe

    def signatures():
        found = {}
        for name, module in list(sys.modules.items()):
            if name.startswith("regpipe"):
                for attr, value in vars(module).items():
                    if isinstance(value, numba.core.dispatcher.Dispatcher):
                        found[f"{name}.{attr}"] = {str(s) for s in value.signatures}
        return found

    bunny = regpipe.datasets.load("stanford-bunny")
    truth = regpipe.RigidTransform.from_rotvec([0.0, 0.0, 0.2], [0.004, 0.0, 0.0])
    scans = [regpipe.datasets.load(f"stanford-bunny-scans/{name}") for name in ("bun045", "bun000")]
    few = bunny.select(np.arange(0, len(bunny), 18))  # 2k points: lloyd spreads them out (splats) for 1500 sites
    inputs = {"mesh": (bunny, bunny.transformed(truth)), "scans": tuple(scans), "few": (few, few.transformed(truth))}
    compiled = []
    for sampler, index, registrar in json.loads(sys.argv[1]):
        pipeline = regpipe.Pipeline(sampler, index=index, registrar=registrar)
        pipeline.warm_up()
        for name, (source, target) in inputs.items():
            if (name == "few" and not sampler.startswith("lloyd")) or (name != "mesh" and sampler.startswith("surface")):
                continue
            before = signatures()
            pipeline.run(source, target)
            after = signatures()
            for kernel, signatures_after in after.items():
                new = signatures_after - before.get(kernel, set())
                if new:
                    compiled.append([sampler, index, name, kernel, sorted(new)])
    print(json.dumps(compiled))
""")


def _fresh_process(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=1200)


@pytest.fixture(scope="module")
def fresh_runs(request) -> dict:
    """The fresh processes of the tests below that this session runs, started together on first use and run side
    by side, one per core (each is one case in a process of its own, as before; they only read the numba cache):
    key -> CompletedProcess."""
    wanted = {}
    for item in request.session.items:
        if getattr(item, "module", None) is not request.module:
            continue
        if item.originalname == "test_a_warmed_up_pipeline_compiles_nothing_while_timed":
            case = item.callspec.params["case"]
            wanted[case] = (SCRIPT, json.dumps([case]))
        elif item.originalname == "test_a_warmed_up_index_compiles_nothing_for_knn_queries":
            wanted["knn"] = (KNN_SCRIPT, json.dumps(["brute", "warm-kdtree", "delaunay", "kdtree"]))
            wanted["knn without warm-up"] = (KNN_SCRIPT, json.dumps(["warm-kdtree", "brute"]), "no warm-up")
        elif item.originalname == "test_the_check_above_can_fail":
            wanted["no warm-up"] = (SCRIPT.replace("pipeline.warm_up()", "pass"), json.dumps(CASES[:1]))
    with concurrent.futures.ThreadPoolExecutor(max(1, min(len(wanted), os.cpu_count() or 1))) as pool:
        started = {key: pool.submit(_fresh_process, *command) for key, command in wanted.items()}
        return {key: future.result() for key, future in started.items()}


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[" ".join(case) for case in CASES])
def test_a_warmed_up_pipeline_compiles_nothing_while_timed(case, fresh_runs):
    """In a fresh process (so no other pipeline has compiled anything), a pipeline's runs after its warm-up add
    no compiled signature to any kernel."""
    out = fresh_runs[case]
    assert out.returncode == 0, out.stderr[-3000:]
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled == [], compiled


KNN_SCRIPT = textwrap.dedent("""
    import json, sys
    import numba, numpy as np, regpipe
    from regpipe.kit import warmup

    def signatures():
        found = {}
        for name, module in list(sys.modules.items()):
            if name.startswith("regpipe"):
                for attr, value in vars(module).items():
                    if isinstance(value, numba.core.dispatcher.Dispatcher):
                        found[f"{name}.{attr}"] = {str(s) for s in value.signatures}
        return found

    bunny = regpipe.datasets.load("stanford-bunny")
    target = bunny.select(np.arange(0, len(bunny), 3))  # read-only points, as a pipeline's
    flat = regpipe.PointCloud(np.c_[target.points[:, :2], np.zeros(len(target))])
    compiled = []
    for spec in json.loads(sys.argv[1]):
        index = regpipe.create("index", spec)
        if not sys.argv[2:]:
            warmup.warm_up(index)
        before = signatures()
        for cloud in (target, flat):
            built = index.build(cloud.points)
            built.query_knn(cloud.points, 20)  # normals estimation: the target's own read-only points
            built.query_knn(cloud.points, 8, 0.005)
            built.query_knn(np.array(cloud.points[:500]) + 0.001, 1, 0.01)  # writeable queries, k = 1
        after = signatures()
        for kernel, signatures_after in after.items():
            new = signatures_after - before.get(kernel, set())
            if new:
                compiled.append([spec, kernel, sorted(new)])
    print(json.dumps(compiled))
""")


@pytest.mark.slow
def test_a_warmed_up_index_compiles_nothing_for_knn_queries(fresh_runs):
    """An index's warm-up compiles its k-NN kernels too, for the calls normals estimation makes (read-only
    target points, k = 20) and for bounded ones; and without the warm-up the check sees brute's compiled, while
    warm-kdtree (C, built at install) compiles nothing even then."""
    out = fresh_runs["knn"]  # brute, warm-kdtree, delaunay, kdtree
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
    out = fresh_runs["knn without warm-up"]  # warm-kdtree, brute
    assert out.returncode == 0, out.stderr[-3000:]
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert any(spec == "brute" and kernel.endswith("._knn") for spec, kernel, _ in compiled), compiled
    assert not [entry for entry in compiled if entry[0] == "warm-kdtree"], compiled


@pytest.mark.slow  # a fresh process, compiling
def test_the_check_above_can_fail(fresh_runs):
    """A kernel first called inside the timed run shows up as a new signature (the check is not vacuous)."""
    out = fresh_runs["no warm-up"]  # the first case without its warm-up
    assert out.returncode == 0, out.stderr[-3000:]
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert any("_moment_chunks" in kernel for _, _, _, kernel, _ in compiled), compiled


class Counting:
    """A component whose warm-up is counted."""

    def __init__(self, label="a"):
        self.label, self.calls = label, 0

    def __repr__(self):
        return f"Counting({self.label!r})"

    def warm_up(self):
        self.calls += 1


def test_warm_up_runs_once_per_component_value():
    a, same, other = Counting("once"), Counting("once"), Counting("other")
    warmup.warm_up(a, same, other, object())  # an object without warm_up has nothing to warm
    warmup.warm_up(a)
    warmup.warm_up(same)
    assert (a.calls, same.calls, other.calls) == (1, 0, 1)


def test_a_failing_warm_up_is_not_marked_warm():
    class Broken(Counting):
        def warm_up(self):
            raise RuntimeError("no")

    broken = Broken("broken")
    for _ in range(2):  # not marked warm: the second call tries again
        with pytest.raises(RuntimeError):
            warmup.warm_up(broken)


def test_pipeline_times_warm_up_apart(bunny):
    source = bunny.select(np.arange(0, len(bunny), 9))
    target = source.transformed(regpipe.RigidTransform.from_rotvec([0.0, 0.0, 0.1]))
    fresh = Counting("pipeline")

    class Sampler:
        def sample(self, cloud, rng):
            return cloud

        def warm_up(self):
            fresh.warm_up()

        def __repr__(self):
            return "Sampler()"

    pipeline = regpipe.Pipeline(Sampler(), registrar="icp(max_iterations=3)")
    first = pipeline.run(source, target)
    second = pipeline.run(source, target)
    assert fresh.calls == 1  # warmed up by the first run only
    for t in (first.timings, second.timings):
        assert t.warmup_s >= 0 and t.total_s == pytest.approx(t.sample_s + t.index_build_s + t.scale_s + t.register_s)
    assert RunRecord.of(first).to_dict()["timings"]["warmup_s"] == first.timings.warmup_s


@pytest.mark.parametrize("spec", ["kdtree", "brute", "warm-kdtree", "delaunay"])
def test_index_warm_up_builds_its_own_copy_and_leaves_the_index_as_it_was(spec):
    index = regpipe.create("index", spec)
    before = repr(index)
    warmup.warm_up(index)
    assert repr(index) == before and index == regpipe.create("index", spec)
    warmup.exercise_index(index)  # builds and queries a separate built index, as often as asked
    assert repr(index) == before


def test_tiny_clouds_are_surfaces():
    cloud, mesh = warmup.tiny_cloud(), warmup.tiny_mesh()
    assert len(np.unique(cloud.points, axis=0)) == len(cloud)
    assert mesh.faces is not None and mesh.faces.max() < len(mesh)
    assert not cloud.points.flags.writeable  # the pipeline's clouds are read-only too


def test_a_class_without_a_repr_is_warmed_once_per_type():
    class Plain:  # the default repr holds the address: every instance would look new
        calls = 0

        def warm_up(self):
            type(self).calls += 1

    warmup.warm_up(Plain(), Plain())
    warmup.warm_up(Plain())
    assert Plain.calls == 1
