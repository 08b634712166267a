"""regpipe.runtime: the parallel runtimes' wait policy, set where unset, before any runtime loads; and recorded."""

import json
import subprocess
import sys

import pytest

from regpipe import runtime
from regpipe.bench.environment import gather
from regpipe.testing import cli, only_plugin, shadowing

WAIT = (*runtime.SETTINGS, "GOMP_SPINCOUNT")


def test_sets_what_is_unset_and_says_so():
    environ = {"PATH": "/bin"}
    state = runtime.configure(environ)
    assert environ == {"PATH": "/bin", **runtime.SETTINGS}
    assert environ["OMP_WAIT_POLICY"] == "PASSIVE"
    assert state.set == runtime.SETTINGS and state.kept == {}
    assert "OMP_WAIT_POLICY=PASSIVE" in state.line()
    again = runtime.configure(environ)  # a second call sets nothing more
    assert again.set == {} and again.kept == runtime.SETTINGS and environ == {"PATH": "/bin", **runtime.SETTINGS}


def test_a_users_wait_policy_wins_for_every_runtime():
    environ = {"OMP_WAIT_POLICY": "ACTIVE"}
    state = runtime.configure(environ)
    assert environ == {"OMP_WAIT_POLICY": "ACTIVE"}  # nor KMP_BLOCKTIME: one explicit choice decides
    assert state.set == {} and state.kept == {"OMP_WAIT_POLICY": "ACTIVE"}


def test_a_users_other_setting_is_kept():
    environ = {"KMP_BLOCKTIME": "200", "GOMP_SPINCOUNT": "1000"}
    state = runtime.configure(environ)
    assert environ == {"KMP_BLOCKTIME": "200", "GOMP_SPINCOUNT": "1000", "OMP_WAIT_POLICY": "PASSIVE"}
    assert state.set == {"OMP_WAIT_POLICY": "PASSIVE"}
    assert state.kept == {"KMP_BLOCKTIME": "200", "GOMP_SPINCOUNT": "1000"}
    assert runtime.wait_variables(environ) == {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "200",
                                               "GOMP_SPINCOUNT": "1000"}


def test_the_switch_that_keeps_the_libraries_defaults():
    environ = {"REGPIPE_KEEP_RUNTIMES": "1"}
    assert runtime.configure(environ).set == {} and environ == {"REGPIPE_KEEP_RUNTIMES": "1"}


def test_in_effect_names_every_variable_and_numbas_pool():
    values = runtime.in_effect({"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "2"})
    assert {*runtime.RUNTIME_VARIABLES, "numba_num_threads", "numba_threading_layer", "set_by_regpipe"} <= set(values)
    assert values["OMP_WAIT_POLICY"] == "PASSIVE" and values["OMP_NUM_THREADS"] == "2"
    assert values["GOMP_SPINCOUNT"] is None
    assert isinstance(values["numba_num_threads"], int) and values["numba_num_threads"] >= 1
    assert json.loads(json.dumps(values)) == values


def test_the_runtimes_loaded_are_named():
    loaded = runtime.loaded_runtimes()
    assert isinstance(loaded, tuple) and all(isinstance(name, str) for name in loaded)


def _child_env(**extra):
    _, env = cli()
    for name in WAIT:
        env.pop(name, None)
    env.pop("REGPIPE_KEEP_RUNTIMES", None)
    return {**env, **extra}


def test_a_fresh_process_loads_no_runtime_on_import_regpipe():
    """So configure() at the CLI's start (after `import regpipe`) is still before every runtime."""
    code = "import regpipe, regpipe.cli, regpipe.bench.executors; from regpipe import runtime; print(runtime.loaded_runtimes())"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_child_env(), timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "()"


@pytest.mark.parametrize("given, expected", [({}, "PASSIVE"), ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE")])
def test_the_command_sets_the_policy_before_it_loads_a_plugin(tmp_path, given, expected):
    """`regpipe plugins` imports open3d in the Open3D plugin's check: the probe standing in for it sees the policy."""
    probe = tmp_path / "seen.json"
    env = shadowing(tmp_path / "shadow", "open3d", "ImportError('probe')")
    (tmp_path / "shadow" / "open3d" / "__init__.py").write_text(
        "import json, os\n"
        f"open({str(probe)!r}, 'w').write(json.dumps({{k: os.environ.get(k) for k in {list(WAIT)!r}}}))\n"
        "raise ImportError('probe')\n")
    command, _ = cli("plugins", "--json")
    done = subprocess.run(command, capture_output=True, text=True, timeout=300,
                          env=_child_env(**only_plugin("open3d"), **env, **given))
    assert done.returncode == 0, done.stderr
    seen = json.loads(probe.read_text())
    assert seen["OMP_WAIT_POLICY"] == expected
    assert seen["KMP_BLOCKTIME"] == ("0" if not given else None)


def test_the_environment_record_has_the_runtime_values(monkeypatch):
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    data = gather().to_dict()
    values = data["runtime"]
    assert values["OMP_WAIT_POLICY"] == "PASSIVE" and values["OMP_NUM_THREADS"] == "3"
    assert values["GOMP_SPINCOUNT"] is None and "NUMBA_NUM_THREADS" in values and "numba_threading_layer" in values
    assert json.loads(json.dumps(data)) == data


def test_the_report_shows_each_runs_parallel_runtimes():
    from regpipe.bench.summary import run_rows

    runtime = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": None, "KMP_BLOCKTIME": "0", "numba_num_threads": 2,
               "numba_threading_layer": "omp", "set_by_regpipe": ["OMP_WAIT_POLICY"]}
    (row,) = run_rows([{"environment": {"runtime": runtime}}])
    assert row["parallel runtimes"] == ["OMP_WAIT_POLICY=PASSIVE (set by regpipe)", "KMP_BLOCKTIME=0",
                                        "numba: 2 threads, omp layer"]
    (older,) = run_rows([{"environment": {}}])  # a run recorded before runtimes were: a dash
    assert older["parallel runtimes"] == ["-"]
