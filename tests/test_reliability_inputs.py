"""Issue 12, items 4, 6, 7 and 9: hostile plugins isolated, a strict spec grammar, numbers that fit, results re-checked.

Each case is provoked for real (through the CLI where a user would meet it) and must end in one line and exit
status 2, or in the correct result.  The misbehaving plugins live in tests/hostile_plugins (see its package doc).
"""

import json
import os
import re
import signal
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
from regpipe.testing import run_cli

import regpipe
from regpipe import Component, Pipeline, PluginError, PointCloud, Registry, RigidTransform, SpecError, parse_spec
from regpipe.builtins.samplers.basic import IdentitySampler
from regpipe.errors import InputError
from regpipe.metrics import pose_error

HOSTILE = Path(__file__).parent / "hostile_plugins"
BROKEN_AT_LOAD = {  # entry-point name -> the reason `regpipe plugins` must give
    "hostile-exit-import": "SystemExit: 0",
    "hostile-interrupt-import": "KeyboardInterrupt: raised by the plugin itself",
    "hostile-exit-hook": "SystemExit: the hook exits on purpose",
}
BROKEN_AT_CHECK = {"hostile-base-check": "Escape: the check escapes on purpose"}
WORKING = ["hostile-printer", "hostile-exit-factory", "hostile-results"]
ALL_BUT_CTRL_C = [*BROKEN_AT_LOAD, *BROKEN_AT_CHECK, *WORKING]
BIG = 10**30  # 31 digits
LITERALS = "(numbers, inf, strings, True/False/None, lists, tuples, dicts)"


def hostile_env(*names: str) -> dict:
    """Only the built-ins and the named hostile plugins."""
    path = os.pathsep.join(p for p in (str(HOSTILE), os.environ.get("PYTHONPATH")) if p)
    return {"PYTHONPATH": path, "REGPIPE_DISABLE_PLUGIN_AUTOLOAD": "1", "REGPIPE_PLUGINS": ",".join(names)}


def error_line(done: subprocess.CompletedProcess) -> str:
    """The one line of a user error (exit status 2), without the 'regpipe: error: ' prefix."""
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.startswith("regpipe: error: "), done.stderr
    return done.stderr.rstrip("\n").removeprefix("regpipe: error: ")


def _load_hostile(monkeypatch) -> Registry:
    monkeypatch.syspath_prepend(str(HOSTILE))
    registry = Registry()
    registry.load_entry_points(autoload=False, allowed=ALL_BUT_CTRL_C)
    return registry


@pytest.fixture
def hostile_registry(monkeypatch):
    return _load_hostile(monkeypatch)


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("clouds") / "blob.npy"
    np.save(path, np.random.default_rng(0).normal(size=(300, 3)))
    return path


# --------------------------------------------------------------------------- item 4: hostile plugins

def test_plugins_that_exit_or_interrupt_are_recorded_as_broken(monkeypatch, capsys):
    hostile_registry = _load_hostile(monkeypatch)
    broken = {b.plugin: b.error for b in hostile_registry.broken}
    for plugin, reason in BROKEN_AT_LOAD.items():
        assert broken[plugin] == reason
    assert all(b.distribution == "regpipe-hostile" for b in hostile_registry.broken)
    names = set(hostile_registry.names("sampler"))
    assert {"identity", "voxel", "printed", "exits-when-built"} <= names  # the others still load
    assert "hostile-scaled" in hostile_registry.names("registrar")
    captured = capsys.readouterr()
    assert captured.out == "" and "hostile-printer: noise in regpipe_components" in captured.err


def test_a_base_exception_in_the_check_marks_the_plugin_broken(hostile_registry):
    with pytest.raises(PluginError, match=r"its plugin 'hostile-base-check' is broken \(Escape: the check escapes"):
        hostile_registry.create("sampler", "hostile-checked")
    assert hostile_registry.check("hostile-base-check") == BROKEN_AT_CHECK["hostile-base-check"]


def test_a_component_that_exits_when_built_is_a_plugin_error(hostile_registry, capsys):
    with pytest.raises(PluginError, match=r"^sampler 'exits-when-built' of plugin 'hostile-exit-factory' failed to "
                                          r"construct: SystemExit: 0$"):
        hostile_registry.create("sampler", "exits-when-built")
    assert isinstance(hostile_registry.create("sampler", "printed"), IdentitySampler)
    captured = capsys.readouterr()
    assert captured.out == "" and "noise when built" in captured.err


def test_the_users_ctrl_c_still_stops_loading(monkeypatch):
    monkeypatch.syspath_prepend(str(HOSTILE))
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        Registry().load_entry_points(autoload=False, allowed=["hostile-ctrl-c"])
    assert signal.getsignal(signal.SIGINT) is before  # the handler noting real signals is gone again


@pytest.mark.slow
def test_cli_plugins_json_stays_json_and_lists_the_broken():
    done = run_cli("plugins", "--json", env=hostile_env(*ALL_BUT_CTRL_C))
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)  # the printer's noise went to stderr
    broken = {r["name"]: r["error"] for r in rows if r["status"] == "broken"}
    assert broken == {**BROKEN_AT_LOAD, **BROKEN_AT_CHECK}
    ok = {r["name"] for r in rows if r["status"] == "ok"}
    assert {"identity", "icp", "printed", "exits-when-built", "hostile-scaled"} <= ok
    for where in ("at import", "in regpipe_components", "in regpipe_check"):
        assert f"hostile-printer: noise {where}" in done.stderr


@pytest.mark.slow
def test_cli_plugins_table_shows_the_reasons():
    done = run_cli("plugins", env=hostile_env(*ALL_BUT_CTRL_C))
    assert done.returncode == 0, done.stderr
    assert "SystemExit: 0" in done.stdout and "KeyboardInterrupt" in done.stdout


@pytest.mark.slow
def test_cli_sample_json_survives_a_printing_component(cloud_file, tmp_path):
    out = tmp_path / "same.npy"
    done = run_cli("sample", str(cloud_file), "--sampler", "printed", "--output", str(out), "--json",
                   env=hostile_env("hostile-printer"))
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["output_points"] == 300
    assert "noise when built" in done.stderr


@pytest.mark.slow
def test_cli_a_component_that_exits_when_built(cloud_file, tmp_path):
    done = run_cli("sample", str(cloud_file), "--sampler", "exits-when-built", "--output", str(tmp_path / "x.npy"),
                   env=hostile_env("hostile-exit-factory"))
    assert error_line(done) == ("sampler 'exits-when-built' of plugin 'hostile-exit-factory' failed to construct: "
                                "SystemExit: 0")
    assert not (tmp_path / "x.npy").exists()


@pytest.mark.slow
def test_cli_ctrl_c_during_plugin_loading_interrupts():
    done = run_cli("plugins", "--json", env=hostile_env("hostile-ctrl-c"))
    assert (done.returncode, done.stdout, done.stderr) == (130, "", "regpipe: interrupted\n")


# --------------------------------------------------------------------------- item 6: strict spec grammar

@pytest.mark.parametrize("text", [
    "random(n=10)(ratio=0.5)",
    "icp(max_iterations=1)(max_correspondence_distance=0.01)",
    "random(n=10)()",
    "random(n=1).x(y=2)",
    "random(n=1)[0](y=2)",
    "random(n=10) # (ratio=0.5)",
    "random(n=10, # ratio=0.5\n)",
])
def test_anything_but_one_parameter_list_is_refused(text):
    with pytest.raises(SpecError) as caught:
        parse_spec(text, where="sampler")
    message = str(caught.value)
    assert message == (f"sampler: spec {text!r}: expected NAME or NAME(key=value, ...): one parameter list, "
                       "no chained calls, attributes, subscripts or comments")
    assert "\n" not in message


@pytest.mark.parametrize("text, message", [
    ("random(n=10).seed", "expected NAME or NAME(key=value, ...), NAME optionally as DIST:NAME"),
    ("random(n=10)[0]", "expected NAME or NAME(key=value, ...), NAME optionally as DIST:NAME"),
    ("random[0](n=1)", "expected NAME or NAME(key=value, ...), NAME optionally as DIST:NAME"),
    ("random(n=os.sep)", f"value of 'n' is not a Python literal {LITERALS}"),
    ("random(n=[1][0])", f"value of 'n' is not a Python literal {LITERALS}"),
    ("random(10)", "parameters must be given as key=value"),
    ("random(n=10) if 1 else (ratio=0.5)", "cannot parse the parameters; expected key=value, ..."),
])
def test_attributes_subscripts_and_positional_arguments_are_refused(text, message):
    with pytest.raises(SpecError) as caught:
        parse_spec(text)
    assert str(caught.value) == f"spec: spec {text!r}: {message}"


def test_strings_holding_brackets_and_hashes_are_still_values():
    assert parse_spec("x(path='a)(b # c')").params == {"path": "a)(b # c"}


def test_cli_refuses_a_chained_spec(cloud_file, tmp_path, run_main):
    out = tmp_path / "x.npy"
    done = run_main("sample", str(cloud_file), "--sampler", "random(n=10)(ratio=0.5)", "--output", str(out))
    assert error_line(done) == ("--sampler: spec 'random(n=10)(ratio=0.5)': expected NAME or NAME(key=value, ...): "
                                "one parameter list, no chained calls, attributes, subscripts or comments")
    assert not out.exists()


# --------------------------------------------------------------------------- item 7: numbers that fit

def _bind(value, annotation=int):
    """Bind ``k=value`` to a component whose one parameter ``k`` has ``annotation`` (None: unannotated)."""
    def factory(k=None):
        return IdentitySampler()

    if annotation is not None:
        factory.__annotations__["k"] = annotation
    return Component("sampler", "numbers", factory).bind({"k": value})


@pytest.mark.parametrize("value", [2**63 - 1, -(2**63), 0])
def test_integers_within_int64_pass(value):
    assert _bind(value) == {"k": value}


@pytest.mark.parametrize("value, shown", [
    (2**63, str(2**63)), (-(2**63) - 1, str(-(2**63) - 1)), (BIG, str(BIG)), (10**5000, "an integer of 16610 bits"),
], ids=["2**63", "-2**63-1", "10**30", "10**5000"])
def test_integers_beyond_int64_are_spec_errors(value, shown):
    with pytest.raises(SpecError) as caught:
        _bind(value)
    assert str(caught.value) == (f"sampler 'numbers': parameter 'k': {shown} does not fit in a 64-bit integer "
                                 "(-2**63 .. 2**63 - 1)")


@pytest.mark.parametrize("value, annotation, message", [
    (float("inf"), float, "parameter 'k': inf is not a finite number$"),
    (float("-inf"), float | None, r"parameter 'k': -inf is not a finite number \(None means no limit here\)$"),
    (float("nan"), float, "parameter 'k': nan is not a finite number$"),
    ([1, [2, BIG]], list, f"parameter 'k': {BIG} does not fit in a 64-bit integer"),
    ({"a": (1.0, float("nan"))}, None, "parameter 'k': nan is not a finite number$"),
    (float("inf"), None, "parameter 'k': inf is not a finite number$"),  # unannotated: checked all the same
])
def test_non_finite_floats_and_nested_numbers_are_spec_errors(value, annotation, message):
    with pytest.raises(SpecError, match=message):
        _bind(value, annotation)


def test_a_self_containing_list_does_not_hang():
    loop = [1.0]
    loop.append(loop)
    assert _bind(loop, list) == {"k": loop}


@pytest.mark.parametrize("spec, message", [
    (f"kdtree(leafsize={BIG})", f"index 'kdtree': parameter 'leafsize': {BIG} does not fit in a 64-bit integer"),
    ("voxel(size=1e999)", "sampler 'voxel': parameter 'size': inf is not a finite number"),
    ("icp(max_correspondence_distance=-1e999)", "registrar 'icp': parameter 'max_correspondence_distance': "
                                                "-inf is not a finite number (None means no limit here)"),
])
def test_builtin_parameters_are_range_checked(spec, message):
    kind = {"kdtree": "index", "voxel": "sampler", "icp": "registrar"}[spec.split("(")[0]]
    with pytest.raises(SpecError) as caught:
        regpipe.create(kind, spec)
    assert str(caught.value).startswith(message)


def _integer_parameters():
    """(kind, name, parameter) of every installed component's integer parameters: adapters' included."""
    for provided in regpipe.default_registry().provided():
        for param in provided.component.params:
            if param.accepts(1) and not param.accepts(1.5):
                yield provided.component.kind, provided.component.name, param.name


@pytest.mark.parametrize("kind, name, param", sorted(_integer_parameters()))
def test_every_integer_parameter_refuses_a_31_digit_number(kind, name, param):
    component = regpipe.default_registry().lookup(kind, name).component
    required = {p.name: 1.0 if p.accepts(1.0) else 1 for p in component.params if p.required}
    expected = f"^{kind} '{name}': parameter '{param}': {BIG} does not fit in a 64-bit integer"
    with pytest.raises(SpecError, match=expected):
        regpipe.default_registry().create(kind, {"name": name, **required, param: BIG})


@pytest.mark.parametrize("spec", [f"kdtree(leafsize={BIG})", f"open3d-icp(max_iterations={BIG})",
                                  f"small-gicp-icp(max_iterations={BIG})", f"kiss-icp(max_points_per_voxel={BIG})"])
def test_cli_huge_integers_exit_2(cloud_file, spec, run_main):
    name = spec.split("(")[0]
    if name not in {n for kind in ("index", "registrar") for n in regpipe.default_registry().names(kind)}:
        pytest.skip(f"{name} is not installed")
    done = run_main("run", str(cloud_file), str(cloud_file), "--index" if name == "kdtree" else "--registrar", spec)
    assert re.fullmatch(rf"(index|registrar) '{name}': parameter '\w+': {BIG} does not fit in a "
                        r"64-bit integer \(-2\*\*63 \.\. 2\*\*63 - 1\)", error_line(done))


@pytest.mark.parametrize("address, reason", [
    ("tls://127.0.0.1:8786", "tls:// needs TLS certificates and the Dask configuration names none"),
    ("inproc://127.0.0.1/1/1", "inproc:// reaches only a scheduler inside this same process, and none listens there"),
    ("inproc://nothing", "inproc:// reaches only a scheduler inside this same process"),
    ("ucx://127.0.0.1:8786", "this address cannot be used (The 'ucx' protocol was removed from Distributed"),
])
def test_unusable_scheduler_addresses_are_spec_errors(address, reason):
    pytest.importorskip("distributed")
    from regpipe.bench.executors import DaskExecutor

    with pytest.raises(SpecError) as caught:
        DaskExecutor(address)
    message = str(caught.value)
    assert message.startswith(f"--scheduler {address!r}: {reason}") and "\n" not in message
    assert message.endswith("; use e.g. tcp://HOST:8786")


def test_an_inproc_scheduler_of_this_process_is_accepted():
    pytest.importorskip("distributed")
    from distributed.comm.inproc import global_manager

    from regpipe.bench.executors import DaskExecutor

    class Listener:  # stands in for an in-process scheduler's listener
        pass

    listener, location = Listener(), global_manager.new_address()
    global_manager.add_listener(location, listener)
    try:
        assert DaskExecutor(f"inproc://{location}").scheduler == f"inproc://{location}"
    finally:
        global_manager.remove_listener(location)


@pytest.mark.parametrize("address", ["tls://127.0.0.1:8786", "inproc://127.0.0.1/1/1", "ucx://127.0.0.1:8786"])
def test_cli_unusable_scheduler_addresses_exit_2(tmp_path, cloud_file, address, run_main):
    pytest.importorskip("distributed")
    config = tmp_path / "c.toml"
    config.write_text(f'[bench]\ntrials = 1\n[[problems]]\nname = "p"\ndataset = "{cloud_file}"\n'
                      '[pipelines.a]\nregistrar = "icp(max_iterations=3)"\n')
    done = run_main("bench", str(config), "--out", str(tmp_path / "o"), "--executor", "dask", "--scheduler", address)
    assert error_line(done).startswith(f"--scheduler {address!r}: ")
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- item 9: results re-checked

@pytest.fixture
def bad_results(monkeypatch):
    monkeypatch.syspath_prepend(str(HOSTILE))
    from regpipe_hostile import bad_results

    return bad_results


@pytest.fixture(scope="module")
def builtins_only():
    registry = Registry()
    registry.load_entry_points(autoload=False)
    return registry


def _run_with(registrar, builtins_only, ground_truth=None):
    cloud = PointCloud(np.random.default_rng(1).normal(size=(50, 3)))
    pipeline = Pipeline(sampler="identity", index="kdtree", registrar=registrar, registry=builtins_only)
    return pipeline.run(cloud, cloud, ground_truth=ground_truth)


@pytest.mark.parametrize("name, problem", [
    ("Scaled", "result: transform: rotation block is not orthonormal (max |R^T R - I| = 3; "
               "scale and shear are not rigid)"),
    ("NanTransform", "result: transform: matrix has non-finite entries"),
    ("Hollow", "result: 'RigidTransform' object has no attribute 'matrix'"),
    ("BadFitness", "result: fitness must lie in [0, 1], got 1.5"),
    ("NegativeRmse", "result: inlier_rmse must be finite and >= 0, got -1.0"),
    ("BadHistory", "history[0]: transform: rotation block is not orthonormal"),
])
def test_results_that_got_around_validation_are_plugin_errors(bad_results, builtins_only, name, problem):
    with pytest.raises(PluginError) as caught:
        _run_with(getattr(bad_results, name)(), builtins_only)
    message = str(caught.value)
    assert message.startswith(f"registrar {name} (from regpipe_hostile.bad_results) returned an invalid {problem}")
    assert message.endswith("; this is a bug in its plugin") and "\n" not in message


def test_an_honest_result_passes(bad_results, builtins_only):
    report = _run_with(bad_results.Honest(), builtins_only, ground_truth=RigidTransform.identity())
    assert report.result.converged and report.error.rotation_deg == 0.0 and report.error.translation == 0.0


@pytest.mark.slow
def test_cli_blames_the_plugin_for_a_scaled_transform(cloud_file):
    done = run_cli("run", str(cloud_file), str(cloud_file), "--registrar", "hostile-scaled", "--json",
                   env=hostile_env("hostile-results"))
    assert error_line(done) == (
        "registrar Scaled (from regpipe_hostile.bad_results) returned an invalid result: transform: rotation block "
        "is not orthonormal (max |R^T R - I| = 3; scale and shear are not rigid); this is a bug in its plugin")
    assert done.stdout == ""


def test_a_ground_truth_beyond_every_cloud_is_refused(builtins_only, bad_results):
    truth = RigidTransform.from_rotation_translation(np.eye(3), [1e200, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may escape
        with pytest.raises(InputError, match=r"^ground truth: moves the source centroid to 1e\+200 from the origin, "
                                             r"beyond the \+-1e\+100 where clouds lie"):
            _run_with(bad_results.Honest(), builtins_only, ground_truth=truth)


def test_errors_of_a_wild_estimate_stay_finite_and_quiet():
    truth = RigidTransform.identity()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        far = pose_error(RigidTransform.from_rotation_translation(np.eye(3), [1e300, 1e300, 1e300]), truth, 2.0)
        edge = pose_error(RigidTransform.from_rotation_translation(np.eye(3), [1.7e308, 0.0, 0.0]), truth, 1e-300)
    assert far.translation == pytest.approx(np.sqrt(3) * 1e300)
    assert far.translation_rel == pytest.approx(far.translation / 2)
    assert edge.translation == 1.7e308 and edge.rotation_deg == 0.0


def test_cli_a_ground_truth_with_a_1e200_translation(cloud_file, tmp_path, run_main):
    truth = tmp_path / "truth.txt"
    RigidTransform.from_rotation_translation(np.eye(3), [1e200, 0.0, 0.0]).save(truth)
    done = run_main("run", str(cloud_file), str(cloud_file), "--registrar", "icp(max_iterations=2)",
                   "--ground-truth", str(truth))
    assert error_line(done) == (
        "ground truth: moves the source centroid to 1e+200 from the origin, beyond the +-1e+100 where clouds lie; "
        "it cannot map this source onto a target (wrong file or units?)")
    assert "RuntimeWarning" not in done.stderr and "inf" not in done.stdout


@pytest.mark.parametrize("spec", [
    "open3d-icp(max_iterations=1099511627776)", "small-gicp-icp(max_iterations=1099511627776)",
    "small-gicp-gicp(num_neighbors=3000000000)", "kiss-icp(max_points_per_voxel=3000000000)",
    "kiss-icp(max_iterations=2147483648)",
])
def test_adapter_counts_past_a_c_int_are_spec_errors(spec):
    """These reach the libraries as C ints: past 2**31 - 1 they are refused, not overflowed in a binding."""
    with pytest.raises(regpipe.SpecError, match="must be <= 2147483647"):
        regpipe.create("registrar", spec)
