"""Plugin code while a pipeline runs (issue 26, item 3): what it raises, prints or leaves behind is named as the
plugin's, and never ends the command looking like success.

The components live in tests/hostile_plugins/regpipe_hostile/misbehave_at_run.py and shadows_builtins.py; each case
is provoked for real, through ``Pipeline.run`` and through ``regpipe run``.
"""

import json
import os

import numpy as np
import pytest

from regpipe import InputError, Pipeline, PluginError, PointCloud, Registry
from regpipe.kit import index_checks
from regpipe.kit.kdtree import KDTreeIndex
from regpipe.testing.cli import cli, run_all

from test_reliability_inputs import HOSTILE, error_line, hostile_env

POINTS = np.random.default_rng(0).normal(size=(300, 3))
SOURCE, TARGET = PointCloud(POINTS + [3.0, 0.0, 0.0]), PointCloud(POINTS)
NAMED = "(regpipe_hostile)"  # the hostile package has no installed RECORD: named by its package


@pytest.fixture
def at_run(monkeypatch) -> Registry:
    monkeypatch.syspath_prepend(str(HOSTILE))
    registry = Registry()
    registry.load_entry_points(autoload=False, allowed=["hostile-at-run", "hostile-shadow", "hostile-exit-import"])
    return registry


def run(registry, **parts):
    return Pipeline(registry=registry, **parts).run(SOURCE, TARGET)


@pytest.mark.parametrize("name, raised", [
    ("run-exit0", "SystemExit(0)"), ("run-exit3", "SystemExit(3)"), ("run-generator-exit", "GeneratorExit()"),
    ("run-interrupt", "KeyboardInterrupt()"),
])
def test_a_base_exception_in_register_is_the_plugins_error(at_run, name, raised):
    with pytest.raises(PluginError) as info:
        run(at_run, registrar=name)
    assert str(info.value).startswith(f"registrar {_class(at_run, name)} {NAMED} raised {raised}: plugin code may "
                                      "not end the process")


def test_an_exception_in_register_names_the_plugin(at_run):
    with pytest.raises(PluginError, match=r"^registrar Divides \(regpipe_hostile\) raised ZeroDivisionError: "
                                          r"division by zero; this is a bug in its plugin$"):
        run(at_run, registrar="run-divides")


def test_an_input_error_raised_inside_a_plugin_names_the_plugin(at_run):
    with pytest.raises(InputError, match=r"^registrar NanMatrix \(regpipe_hostile\): transform: matrix has "
                                         "non-finite entries"):
        run(at_run, registrar="run-nan-matrix")


def test_prints_inside_register_go_to_stderr(at_run, capsys):
    run(at_run, registrar="run-prints")
    out, err = capsys.readouterr()
    assert "hello from the plugin's print" in err and "print" not in out


def test_an_index_that_ignores_max_distance_is_caught_at_run_time(at_run):
    with pytest.raises(PluginError, match=r"index _Unbounded \(regpipe_hostile\) answered query \d+ with \(distance "
                                          r"[0-9.]+, row \d+\) under max_distance [0-9.]+: past the bound"):
        run(at_run, index="run-unbounded", registrar="icp")


def test_an_index_whose_neighbourhood_search_raises_is_named_when_normals_ask_for_it(at_run):
    with pytest.raises(PluginError, match=r"^index BrokenNeighbourhoodsIndex \(regpipe_hostile\) raised "
                                          r"ZeroDivisionError: division by zero in query_neighbourhoods; this is a "
                                          r"bug in its plugin$"):
        run(at_run, index="run-broken-neighbourhoods", registrar="regpipe:icp-plane")


@pytest.mark.parametrize("distances, rows, bound, fragment", [
    ([0.5, 2.0], [0, 1], 1.0, "answered query 1 with (distance 2.0, row 1) under max_distance 1.0"),
    ([0.5, np.inf], [0, 1], 1.0, "(distance inf, row 1)"),  # a miss with a row
    ([0.5, 0.25], [0, -1], None, "(distance 0.25, row -1)"),  # a row of -1 with a distance
    ([0.5, np.nan], [0, 1], None, "(distance nan, row 1)"),
])
def test_answers_that_break_the_bound(distances, rows, bound, fragment):
    with pytest.raises(PluginError) as info:
        index_checks.checked_answer(object(), np.array(distances), np.array(rows), 2, bound)
    assert fragment in str(info.value)


def test_answers_within_the_bound_pass():
    built = KDTreeIndex().build(POINTS)
    distances, rows = index_checks.nearest(built, POINTS[:50] + 0.3, 0.4)
    assert np.isinf(distances).any() and (rows == -1).sum() == np.isinf(distances).sum()


def test_defaults_mean_regpipes_own_whatever_else_provides_the_names(at_run):
    # hostile-shadow gives sampler identity, index warm-kdtree and a registrar icp-plane that exits
    assert len(at_run._by_name[("registrar", "icp-plane")]) == 2
    pipeline = Pipeline(registry=at_run)
    assert type(pipeline.registrar).__module__.startswith("regpipe.builtins")
    assert type(pipeline.index).__module__.startswith("regpipe.builtins")
    assert pipeline.run(TARGET, TARGET).result.converged


def test_an_unknown_name_says_why_plugins_are_broken(at_run):
    with pytest.raises(Exception, match=r"unknown registrar 'nope'; .* \(broken plugins, whose components are "
                                        r"missing: hostile-exit-import: SystemExit: 0; see `regpipe plugins`\)"):
        Pipeline(registrar="nope", registry=at_run)


def _class(registry, name):
    return registry.lookup("registrar", name).component.factory.__name__


# --------------------------------------------------------------------------- through the command


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clouds")
    np.save(folder / "source.npy", SOURCE.points)
    np.save(folder / "target.npy", TARGET.points)
    return str(folder / "source.npy"), str(folder / "target.npy")


@pytest.mark.slow
def test_cli_plugins_misbehaving_at_run_time(clouds):
    env = hostile_env("hostile-at-run", "hostile-shadow")
    cases = {name: ["run", *clouds, "--registrar", name]
             for name in ("run-exit0", "run-exit3", "run-generator-exit", "run-interrupt", "run-nan-matrix")}
    cases["prints"] = ["run", *clouds, "--registrar", "run-prints", "--json"]
    cases["thread"] = ["run", *clouds, "--registrar", "run-thread", "--json"]  # in regpipe run's child
    cases["thread-sample"] = ["sample", clouds[0], "--sampler", "run-thread-sampler", "--output", clouds[0] + ".out.npy",
                              "--json"]  # in the command's own process
    cases["unbounded"] = ["run", *clouds, "--index", "run-unbounded", "--registrar", "icp"]
    cases["defaults"] = ["run", *clouds, "--json"]
    cases["warns"] = ["run", *clouds, "--registrar", "run-warns", "--json"]
    cases["warns-debug"] = ["--debug", "run", *clouds, "--registrar", "run-warns", "--json"]
    # the thread left sleeping for an hour must hold nothing up: a command still running at the timeout fails here
    done = run_all({name: cli(*args, env=env) for name, args in cases.items()}, timeout=120)
    for name in ("run-exit0", "run-exit3", "run-generator-exit", "run-interrupt"):
        assert "raised" in error_line(done[name]) and "plugin code may not end the process" in error_line(done[name])
    assert error_line(done["run-nan-matrix"]).startswith("registrar NanMatrix (regpipe_hostile): transform:")
    assert "past the bound" in error_line(done["unbounded"])
    for name in ("prints", "thread", "defaults", "warns", "warns-debug"):
        assert done[name].returncode == 0, done[name].stderr
        assert json.loads(done[name].stdout)["status"] == "ok"  # stdout is the document alone
    assert done["thread-sample"].returncode == 0 and json.loads(done["thread-sample"].stdout)["output_points"] == 300
    assert "hello from the plugin's print" in done["prints"].stderr
    assert "hello from the plugin's fd 1" in done["prints"].stderr
    assert "1 thread(s) left running by plugin code ('sampler-sleeper')" in done["thread-sample"].stderr
    assert "warning" not in done["warns"].stderr.lower()  # other libraries' warnings: the debug output's
    assert ("regpipe: debug: UserWarning (misbehave_at_run.py:" in done["warns-debug"].stderr
            and "a library's warning, on two lines\n" in done["warns-debug"].stderr)


def test_json_stdout_moves_fd_1_and_restores_it(tmp_path, capsys):
    from regpipe.cli import guards

    # fd 1 itself, as the command sees it: a file here, so that what lands where can be read back
    out, err = tmp_path / "out", tmp_path / "err"
    saved_out, saved_err = os.dup(1), os.dup(2)
    import sys

    saved_stdout = sys.stdout
    try:
        with open(out, "wb") as o, open(err, "wb") as e:
            os.dup2(o.fileno(), 1)
            os.dup2(e.fileno(), 2)
            sys.stdout = open(1, "w", closefd=False)
            with guards.json_stdout():
                os.write(1, b"noise\n")
                print("more noise")
                print('{"a": 1}', file=guards.json_output())
            sys.stdout.flush()
            os.write(1, b"after\n")
    finally:
        sys.stdout = saved_stdout
        os.dup2(saved_out, 1)
        os.dup2(saved_err, 2)
        os.close(saved_out)
        os.close(saved_err)
    assert out.read_text() == '{"a": 1}\nafter\n'
    assert err.read_text() == "noise\n"  # fd 1 -> fd 2
    assert "more noise" in capsys.readouterr().err  # sys.stdout -> sys.stderr (pytest's, here)
