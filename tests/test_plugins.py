import json
import os

import numpy as np
import pytest

import regpipe
from regpipe import Component, PluginError, Registry, SpecError
from regpipe.builtins.samplers import IdentitySampler

from conftest import run_cli

CORE = {("sampler", "identity"), ("sampler", "random"), ("sampler", "voxel"),
        ("index", "kdtree"), ("index", "brute"), ("registrar", "icp")}


def builtins():
    """Everything regpipe's own entry points provide."""
    registry = Registry()
    registry.load_entry_points(autoload=False)
    return keys(registry)


@pytest.fixture
def plugin_registry(testplugin_path, monkeypatch):
    monkeypatch.syspath_prepend(str(testplugin_path))
    registry = Registry()
    registry.load_entry_points(autoload=True)
    return registry


def keys(registry):
    return {(p.component.kind, p.component.name) for p in registry.provided()}


def test_builtins_come_through_regpipe_entry_points():
    registry = Registry()
    registry.load_entry_points(autoload=False)
    assert CORE <= keys(registry)
    for provided in registry.provided():
        assert provided.distribution == "regpipe"
        assert provided.plugin.startswith("builtin-")
        assert provided.version == regpipe.__version__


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
    # a name clash loses only the clashing component
    assert "already provided by plugin 'builtin-samplers'" in broken["testplugin-clash"].error
    assert plugin_registry.lookup("sampler", "voxel").plugin == "builtin-samplers"
    assert plugin_registry.lookup("sampler", "clash-fresh").plugin == "testplugin-clash"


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
    assert regpipe.default_registry().lookup("sampler", "voxel").component.params[0].required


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
    assert {"testplugin-broken-import", "testplugin-broken-hook", "testplugin-clash", "testplugin-lazy"} <= set(broken)
    assert all(r["error"] for r in broken.values())

    off = run_cli("plugins", "--json", env={**env, "REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert {(r["kind"], r["name"]) for r in json.loads(off.stdout)} == builtins()

    picked = run_cli("plugins", "--json", env={**env, "REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1",
                                               "REGPIPE_PLUGINS": "testplugin-good"})
    assert ("sampler", "every-kth") in {(r["kind"], r["name"]) for r in json.loads(picked.stdout)}


def test_cli_runs_a_plugin_component(testplugin_path, tmp_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "thin.ply"
    done = run_cli("sample", "dataset:stanford-bunny", "--sampler", "every-kth(k=10)", "--output", str(out),
                   "--json", env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["input_points"] == 35947 and summary["output_points"] == 3595
    assert len(regpipe.read_cloud(out)) == 3595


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


def test_cli_plugins_runs_the_checks(testplugin_path):
    env = {"PYTHONPATH": os.pathsep.join([str(testplugin_path), os.environ.get("PYTHONPATH", "")])}
    rows = json.loads(run_cli("plugins", "--json", env=env).stdout)
    lazy = [r for r in rows if r["plugin"] == "testplugin-lazy"]
    assert [(r["status"], r["error"]) for r in lazy] == [("broken", "ImportError: the lazy library cannot be loaded here")]
