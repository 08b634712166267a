import json
import os
import re

import numpy as np
import pytest

import regpipe
from regpipe import Component, PluginError, Registry, SpecError
from regpipe import registry as registry_module
from regpipe.registry import BUILTIN_PLUGINS as PLUGINS
from regpipe.builtins.samplers.basic import IdentitySampler

from regpipe.testing import run_cli

CORE = {("sampler", "identity"), ("sampler", "random"), ("sampler", "voxel"),
        ("index", "kdtree"), ("index", "brute"), ("registrar", "icp")}


def builtins():
    """Everything regpipe's own built-in plugins provide."""
    registry = Registry()
    registry.load_builtins()
    return keys(registry)


@pytest.fixture
def plugin_registry(testplugin_path, monkeypatch):
    monkeypatch.syspath_prepend(str(testplugin_path))
    registry = Registry()
    registry.load_entry_points(autoload=True)
    return registry


def keys(registry):
    return {(p.component.kind, p.component.name) for p in registry.provided()}


def test_builtins_are_imported_by_module_name(monkeypatch):
    # no entry point at all (an uninstalled checkout): the built-ins are still there
    monkeypatch.setattr(registry_module.metadata, "entry_points", lambda **kwargs: [])
    registry = Registry()
    registry.load_entry_points(autoload=True)
    assert CORE <= keys(registry) and not registry.broken
    assert {p.plugin for p in registry.provided()} == set(PLUGINS)
    for provided in registry.provided():
        assert provided.distribution == "regpipe"
        assert provided.version == regpipe.__version__


def test_a_new_builtin_module_needs_no_reinstall(monkeypatch, tmp_path):
    (tmp_path / "regpipe_new_builtin.py").write_text(
        "import regpipe\n"
        "from regpipe.builtins.samplers.basic import IdentitySampler\n"
        "@regpipe.hookimpl\n"
        "def regpipe_components():\n"
        "    return [regpipe.Component('sampler', 'brand-new', IdentitySampler)]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(PLUGINS, "builtin-brand-new", "regpipe_new_builtin")
    registry = Registry()
    registry.load_builtins()
    assert registry.lookup("sampler", "brand-new").distribution == "regpipe"


def test_installed_plugin_is_discovered(plugin_registry):
    provided = plugin_registry.lookup("sampler", "every-kth")
    assert (provided.distribution, provided.version, provided.plugin) == ("regpipe-testplugin", "1.2.3", "testplugin-good")
    sampler = plugin_registry.create("sampler", "every-kth(k=3)")
    out = sampler.sample(regpipe.PointCloud(np.arange(30.0).reshape(10, 3)), np.random.default_rng())
    assert len(out) == 4
    assert builtins() <= keys(plugin_registry)  # the broken plugins did not take the others down


def test_broken_plugins_are_reported_by_name_and_reason(plugin_registry):
    broken = {b.plugin: b for b in plugin_registry.broken}
    assert "regpipe_testplugin_missing_dependency" in broken["testplugin-broken-import"].error
    assert "ModuleNotFoundError" in broken["testplugin-broken-import"].error
    assert "broken on purpose" in broken["testplugin-broken-hook"].error
    assert broken["testplugin-broken-hook"].distribution == "regpipe-testplugin"
    assert "testplugin-clash" not in broken  # sharing a name with another distribution is no fault


def test_a_name_two_distributions_provide_must_be_qualified(plugin_registry, bunny):
    # regpipe-testplugin also provides a sampler "voxel": the bare name is ambiguous, everywhere a spec goes
    message = ("sampler 'voxel' is provided by regpipe (plugin 'builtin-samplers') and regpipe-testplugin "
               "(plugin 'testplugin-clash'); name one: 'regpipe:voxel' or 'regpipe-testplugin:voxel'")
    with pytest.raises(SpecError, match=re.escape(message)):
        plugin_registry.create("sampler", "voxel(size=0.01)")
    with pytest.raises(SpecError, match=re.escape(f"target_sampler: {message}")):
        regpipe.Pipeline(target_sampler={"name": "voxel", "size": 0.01}, registry=plugin_registry)
    assert plugin_registry.lookup("sampler", "regpipe:voxel").plugin == "builtin-samplers"
    assert plugin_registry.lookup("sampler", "regpipe-testplugin:voxel").plugin == "testplugin-clash"
    assert plugin_registry.lookup("sampler", "Regpipe_Testplugin:voxel").plugin == "testplugin-clash"  # as pip compares
    built = plugin_registry.create("sampler", "regpipe:voxel(size=0.01)")
    assert len(built.sample(bunny, np.random.default_rng(0))) < len(bunny)
    assert isinstance(plugin_registry.create("sampler", "regpipe-testplugin:voxel"), IdentitySampler)
    # a name only one distribution gives stays bare, and may be qualified too
    assert plugin_registry.lookup("sampler", "regpipe-testplugin:clash-fresh").plugin == "testplugin-clash"
    assert plugin_registry.lookup("sampler", "clash-fresh").plugin == "testplugin-clash"
    with pytest.raises(SpecError, match="'regpipe' provides no sampler 'clash-fresh'; use one of "
                                        "'regpipe-testplugin:clash-fresh'"):
        plugin_registry.lookup("sampler", "regpipe:clash-fresh")
    names = plugin_registry.names("sampler")
    assert {"regpipe:voxel", "regpipe-testplugin:voxel", "clash-fresh"} <= set(names) and "voxel" not in names


def test_one_distribution_gives_a_name_once():
    registry = Registry()
    registry.add(Component("sampler", "twice", IdentitySampler), plugin="a", distribution="dist-one")
    with pytest.raises(PluginError, match="already provided by plugin 'a' of the same distribution"):
        registry.add(Component("sampler", "twice", IdentitySampler), plugin="b", distribution="dist_one")
    registry.add(Component("sampler", "twice", IdentitySampler), plugin="c", distribution="dist-two")
    assert registry.lookup("sampler", "dist-two:twice").plugin == "c"


@pytest.mark.slow
def test_cli_names_the_clash_and_takes_the_qualified_spelling(testplugin_path, tmp_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "thin.ply"
    bare = run_cli("sample", "dataset:stanford-bunny", "--sampler", "voxel(size=0.01)", "--output", str(out), env=env)
    assert bare.returncode == 2 and not out.exists()
    assert "'regpipe:voxel' or 'regpipe-testplugin:voxel'" in bare.stderr
    picked = run_cli("sample", "dataset:stanford-bunny", "--sampler", "regpipe:voxel(size=0.01)",
                     "--output", str(out), "--json", env=env)
    assert picked.returncode == 0, picked.stderr
    assert json.loads(picked.stdout)["output_points"] < 35947


def test_bench_configs_take_qualified_names(tmp_path):
    from regpipe.bench.config import load_config

    path = tmp_path / "bench.toml"
    path.write_text('''
[[problems]]
name = "p"
type = "synthetic"
dataset = "stanford-bunny"
[pipelines.q]
sampler = "regpipe-testplugin:voxel"
registrar = { name = "regpipe:icp", max_iterations = 5 }
''')
    config = load_config(path)
    assert str(config.pipeline("q").sampler) == "regpipe-testplugin:voxel"
    assert str(config.pipeline("q").registrar) == "regpipe:icp(max_iterations=5)"


class OldStyleIndex:
    """An index written before hints: build returns itself, query has no hint parameter."""

    def build(self, points):
        from scipy.spatial import cKDTree

        self.tree = cKDTree(points)
        return self

    def query(self, points, max_distance=None):
        bound = np.inf if max_distance is None else max_distance
        distances, rows = self.tree.query(points, distance_upper_bound=bound)
        rows = rows.astype(np.int64)
        rows[~np.isfinite(distances)] = -1
        return distances, rows


def test_an_index_whose_query_takes_no_hint_is_named_before_any_query(bunny):
    pipeline = regpipe.Pipeline(index=OldStyleIndex())  # it has the methods, so it resolves
    with pytest.raises(PluginError, match=r"index OldStyleIndex \(from test_plugins\) built a OldStyleIndex whose "
                                          r"query takes no `hint`.*query\(points, max_distance=None, hint=None\)"):
        pipeline.run(bunny, bunny)


def test_component_breaking_its_protocol(plugin_registry, bunny):
    with pytest.raises(PluginError, match="'not-a-sampler' of plugin 'testplugin-good'.*not a Sampler"):
        plugin_registry.create("sampler", "not-a-sampler")
    pipeline = regpipe.Pipeline(sampler="wrong-output", registry=plugin_registry)
    with pytest.raises(PluginError, match="returned a ndarray, not a PointCloud"):
        pipeline.run(bunny, bunny)


def test_plugin_factory_validation_becomes_spec_error(plugin_registry):
    with pytest.raises(SpecError, match="k must be >= 1"):
        plugin_registry.create("sampler", "every-kth(k=0)")
    with pytest.raises(SpecError, match="has no parameter 'j'; accepted parameters: k: int = 2"):
        plugin_registry.create("sampler", "every-kth(j=0)")


def test_autoload_can_be_disabled_and_plugins_chosen(testplugin_path, monkeypatch):
    monkeypatch.syspath_prepend(str(testplugin_path))
    off = Registry()
    off.load_entry_points(autoload=False)
    assert keys(off) == builtins() and not off.broken
    assert all(p.distribution == "regpipe" for p in off.provided())
    chosen = Registry()
    chosen.load_entry_points(autoload=False, allowed=["testplugin-good"])
    assert keys(chosen) - builtins() == {
        ("sampler", "every-kth"), ("sampler", "not-a-sampler"), ("sampler", "wrong-output"), ("sampler", "crashes"), ("sampler", "slow-warm-up")}


def test_unknown_component_lists_the_known_ones():
    known = ", ".join(regpipe.default_registry().names("sampler"))
    assert {"identity", "random", "voxel"} <= set(known.split(", "))
    with pytest.raises(SpecError, match=f"unknown sampler 'voxl'; known sampler names: {known}$"):
        regpipe.create("sampler", "voxl")
    with pytest.raises(SpecError, match="unknown component kind"):
        regpipe.create("filter", "voxel")


def test_python_registration_and_aliases():
    registry = Registry()
    registry.load_entry_points(autoload=False)
    assert isinstance(registry.create("registrar", "icp-point-to-point"), type(registry.create("registrar", "icp")))
    registry.add(Component("sampler", "mine", IdentitySampler))
    assert isinstance(registry.create("sampler", "mine"), IdentitySampler)
    with pytest.raises(PluginError, match="already provided"):
        registry.add(Component("sampler", "mine", IdentitySampler))
    assert registry.lookup("sampler", "python:mine").component.name == "mine"  # no distribution: its plugin's name

    class Plugin:
        @regpipe.hookimpl
        def regpipe_components(self):
            return [Component("sampler", "from-object", IdentitySampler)]

    registry.register_plugin(Plugin(), "object-plugin")
    assert registry.lookup("sampler", "from-object").plugin == "object-plugin"


def test_component_declarations_are_validated():
    with pytest.raises(ValueError, match="kind"):
        Component("filter", "x", IdentitySampler)
    with pytest.raises(ValueError, match="name"):
        Component("sampler", "has space", IdentitySampler)


def test_declared_parameters_come_from_the_code():
    icp = regpipe.default_registry().lookup("registrar", "icp").component
    params = {p.name: p for p in icp.params}
    assert params["max_iterations"].default == 30
    assert params["max_correspondence_distance"].default is None
    assert params["max_iterations"].doc
    voxel = {p.name: p for p in regpipe.default_registry().lookup("sampler", "voxel").component.params}
    assert voxel["size"].default is None and voxel["points"].default is None  # one of the two, checked when made
    assert params["max_correspondence_distance"].infinite and not params["max_iterations"].infinite


@pytest.mark.slow
def test_cli_lists_plugins_with_status(testplugin_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    done = run_cli("plugins", "--json", env=env)
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)
    assert all(set(r) >= {"kind", "name", "distribution", "version", "status", "error"} for r in rows)
    ok = {(r["kind"], r["name"]): r for r in rows if r["status"] == "ok"}
    assert builtins() <= set(ok)
    assert ok[("sampler", "every-kth")]["distribution"] == "regpipe-testplugin"
    broken = {r["name"]: r for r in rows if r["status"] == "broken"}
    assert {"testplugin-broken-import", "testplugin-broken-hook", "testplugin-lazy"} <= set(broken)
    shared = {r["qualified_name"] for r in rows if r["shared"]}
    assert {"regpipe:voxel", "regpipe-testplugin:voxel"} <= shared
    assert ok[("sampler", "every-kth")]["parameters"] == [
        {"name": "k", "type": "int", "required": False, "default": 2, "doc": ""}]
    icp = {q["name"]: q for q in ok[("registrar", "icp")]["parameters"]}
    assert icp["max_iterations"] == {"name": "max_iterations", "type": "int", "required": False, "default": 30,
                                     "doc": "iteration limit"}
    assert icp["max_correspondence_distance"]["type"] == "float | None"
    voxel = next(r for r in rows if r.get("qualified_name") == "regpipe:voxel")["parameters"]
    assert voxel[0] == {"name": "size", "type": "float | None", "required": False, "default": None,
                        "doc": "voxel edge length"}
    assert voxel[1]["name"] == "points" and voxel[1]["default"] is None

    table = run_cli("plugins", env=env)
    assert table.returncode == 0, table.stderr
    assert "max_iterations: int = 30  (iteration limit)" in table.stdout
    assert "size: float = required  (voxel edge length)" in table.stdout
    assert "regpipe-testplugin:voxel" in table.stdout
    assert "broken plugins" in table.stdout and "testplugin-broken-hook" in table.stdout
    assert all(r["error"] for r in broken.values())

    off = run_cli("plugins", "--json", env={**env, "REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert {(r["kind"], r["name"]) for r in json.loads(off.stdout)} == builtins()

    picked = run_cli("plugins", "--json", env={**env, "REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1",
                                               "REGPIPE_PLUGINS": "testplugin-good"})
    assert ("sampler", "every-kth") in {(r["kind"], r["name"]) for r in json.loads(picked.stdout)}


@pytest.mark.slow
def test_cli_runs_a_plugin_component(testplugin_path, tmp_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "thin.ply"
    done = run_cli("sample", "dataset:stanford-bunny", "--sampler", "every-kth(k=10)", "--output", str(out),
                   "--json", env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["input_points"] == 35947 and summary["output_points"] == 3595
    assert len(regpipe.read_cloud(out)) == 3595


@pytest.mark.slow
def test_cli_internal_error_exits_1_with_a_hint(testplugin_path, tmp_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    args = ["sample", "dataset:stanford-bunny", "--sampler", "crashes", "--output", str(tmp_path / "x.ply")]
    done = run_cli(*args, env=env)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        "regpipe: internal error: ZeroDivisionError: a bug inside the plugin (rerun with --debug for the traceback)"]
    debug = run_cli("--debug", *args, env=env)
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "ZeroDivisionError" in debug.stderr


def test_a_failing_check_marks_the_plugin_broken(plugin_registry):
    assert plugin_registry.lookup("sampler", "lazy-sampler").plugin == "testplugin-lazy"
    with pytest.raises(PluginError, match="'lazy-sampler' cannot be used: its plugin 'testplugin-lazy' is broken "
                                          r"\(ImportError: the lazy library cannot be loaded here\)"):
        plugin_registry.create("sampler", "lazy-sampler")
    assert ("sampler", "lazy-sampler") not in keys(plugin_registry)
    assert any(b.plugin == "testplugin-lazy" and "lazy library" in b.error for b in plugin_registry.broken)
    assert plugin_registry.create("sampler", "every-kth")  # the others are untouched


@pytest.mark.slow
def test_cli_plugins_runs_the_checks(testplugin_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    rows = json.loads(run_cli("plugins", "--json", env=env).stdout)
    lazy = [r for r in rows if r["plugin"] == "testplugin-lazy"]
    assert [(r["status"], r["error"]) for r in lazy] == [("broken", "ImportError: the lazy library cannot be loaded here")]
