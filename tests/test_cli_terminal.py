"""What the CLI prints for a person at a terminal: tables that fit 80 columns (wrapped, or columns left out by
priority, `--wide` for all), the lines that say kernels are compiling or were loaded from the cache, and the warning
at the end of a test run whose browser test was skipped."""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import pytest
from rich.cells import cell_len
from rich.console import Console

from regpipe.bench import runner
from regpipe.bench.summary import COLUMNS as SUMMARY_COLUMNS
from regpipe.cli import tables
from regpipe.kit import warmup
from regpipe.testing import run_all, run_cli
from regpipe.testing.cli import cli

ROOT = Path(__file__).parents[1]
SCANS = "dataset:stanford-bunny-scans/"
REAL = ROOT / "docs" / "paper" / "real-data" / "results.jsonl"  # long problem and pipeline names, a recall column


def row(problem, pipeline, **values) -> dict:
    """A summary row (regpipe.bench.summary.summarise's keys) of made-up medians."""
    made = dict.fromkeys(SUMMARY_COLUMNS) | {
        "problem": problem, "pipeline": pipeline, "trials": 20, "ok": 20, "timeouts": 0, "errors": 0,
        "success_rate": 1.0, "rotation_error_deg_median": 0.0654321, "translation_error_rel_median": 0.000712,
        "iterations_median": 15.5, "time_to_accuracy_s_median": 2.34567, "total_s_median": 12.3456,
        "sample_s_median": 0.00123, "index_build_s_median": 0.0456, "register_s_median": 11.2345}
    return made | values


ROWS = [
    row("bunny-scans/bun045-bun000", "fpfh-ransac-then-icp-plane", coarse_s_median=1.25, recall_rate=0.95),
    row("bunny-synthetic", "lloyd-half-warm", success_rate=1 / 3, trials=3, timeouts=1, errors=1),
    row("3dmatch-redkitchen/0-4", "kiss-matcher-then-icp-plane", recall_rate=None),
]


def rendered(renderable, width: int = 80) -> str:
    console = Console(width=width, record=True, file=open(os.devnull, "w"))
    console.print(renderable)
    return console.export_text()


def longest(text: str) -> int:
    return max(cell_len(line) for line in text.splitlines())


def words(text: str) -> str:
    """The text without a table's rules and without spaces."""
    return "".join(ch for ch in text if ch not in "│┃┏┓┗┛┡┩└┘┳┻╇┴━─ \n")


def column(text: str, i: int) -> str:
    """Column ``i`` of the table in ``text``, its lines one after the other without spaces: a cell wrapped onto
    several lines reads as it did before."""
    return "".join("".join(line.replace("┃", "│").split("│")[i + 1].split())
                   for line in text.splitlines() if line[:1] in "│┃")


# --------------------------------------------------------------------------- tables at 80 columns

def test_the_bench_table_fits_80_columns_without_cutting_a_cell():
    text = rendered(tables.bench_table(ROWS, width=80))
    assert longest(text) <= 80 and "…" not in text, text
    flat = words(text)
    for r in ROWS:  # names whole, the columns always kept whole
        for kept in (r["problem"], r["pipeline"], f"{r['success_rate']:.0%}of{r['trials']}"):
            assert kept in flat, (kept, text)
    assert "not shown at 80 columns:" in text and "--wide" in text  # what was left out is said
    left_out = " ".join(text.split("not shown at 80 columns:")[1].split())
    assert "sample / index / register s" in left_out and "iters" in left_out
    headers = [c.header for c in tables.bench_table(ROWS, width=80).columns]
    assert headers[:4] == ["problem", "pipeline", "success", "rot err deg"], headers  # priority 0 stays
    assert "roterrdeg" in column(text, 3)


def test_wide_shows_every_column_at_full_width():
    shown = tables.bench_table(ROWS, wide=True)
    text = rendered(shown, width=tables.table_width([c.width for c in shown.columns]))
    for header in ("problem", "pipeline", "success", "recall", "rot err deg", "trans err rel", "iters", "to acc. s",
                   "total s", "sample / index / register s", "timeout / error"):
        assert f" {header} " in text, header  # on one line: nothing wrapped
    assert "not shown" not in text and "…" not in text
    assert "0.0012 / 0.046 / 1.2+11" in text  # the coarse stage's time before the registrar's
    assert len(text.splitlines()) == 4 + len(ROWS) + 1  # title, rules and header on one line each, a line a row


def test_show_widens_the_console_for_wide():
    console = Console(width=80, record=True, file=open(os.devnull, "w"))
    tables.show_bench(console, ROWS, wide=True)
    text = console.export_text()
    assert longest(text) > 80 and "sample / index / register s" in text and "…" not in text


def test_columns_go_by_priority_the_rightmost_of_equals_first():
    columns = [tables.Column("a"), tables.Column("b", 1), tables.Column("c", 2), tables.Column("d", 1)]
    cells = [["x" * 20, "y" * 20, "z" * 20, "w" * 20]]
    assert tables.layout(columns, cells, None) == ([0, 1, 2, 3], [20, 20, 20, 20])
    assert tables.layout(columns, cells, 200) == ([0, 1, 2, 3], [20, 20, 20, 20])
    assert tables.layout(columns, cells, 80)[0] == [0, 1, 3]  # c (2) first
    assert tables.layout(columns, cells, 60)[0] == [0, 1]  # then d, the rightmost of the 1s
    assert tables.layout(columns, cells, 30)[0] == [0]


def test_cells_wrap_at_spaces_before_a_column_is_left_out():
    columns = [tables.Column("name"), tables.Column("description"), tables.Column("extra", 1)]
    cells = [["stanford-bunny", "a long description that wraps well at its many spaces", "x"]]
    kept, widths = tables.layout(columns, cells, 50)
    assert kept == [0, 1, 2] and tables.table_width(widths) <= 50
    text = rendered(tables.table("t", columns, cells, width=50), width=50)
    assert longest(text) <= 50 and "…" not in text and "stanford-bunny" in text


def test_a_word_wider_than_the_console_is_folded_not_cut():
    text = rendered(tables.table("t", ["name", "value"], [["x" * 100, "y"]], width=40), width=40)
    assert longest(text) <= 40 and "…" not in text and words(text).count("x") == 100


def test_regpipe_run_prints_a_table_of_80_columns(run_main, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    done = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--sampler", "random(n=1500)",
                    "--registrar", "icp(max_iterations=4)")
    assert done.returncode == 0, done.stderr
    table = [line for line in done.stdout.splitlines() if line[:1] in "┏┃┡│└"]
    assert table and max(cell_len(line) for line in table) <= 80 and "…" not in done.stdout, done.stdout
    assert "time:sample/index/register/total[s]" in column(done.stdout, 0)  # wrapped, not cut


@pytest.mark.slow  # two reports drawn (their plots)
def test_regpipe_report_fits_80_columns_and_wide_shows_all(run_main, monkeypatch, tmp_path):
    shutil.copy(REAL, tmp_path / "results.jsonl")
    monkeypatch.setenv("COLUMNS", "80")
    done = run_main("report", str(tmp_path))
    assert done.returncode == 0, done.stderr
    table = done.stdout.split("\nwrote ")[0]
    assert longest(table) <= 80 and "…" not in table, table
    assert "not shown at 80 columns:" in table and "kiss-matcher-then-icp-plane" in table
    wide = run_main("report", str(tmp_path), "--wide")
    assert wide.returncode == 0, wide.stderr
    assert "not shown" not in wide.stdout and "…" not in wide.stdout
    assert " sample / index / register s " in wide.stdout and " recall " in wide.stdout


# --------------------------------------------------------------------------- compiling, or loaded from the cache

def test_a_warm_run_says_loaded_from_cache_and_prints_no_compile_line(run_main):
    first = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--sampler", "random(n=1000)",
                     "--registrar", "icp(max_iterations=11)")
    assert first.returncode == 0, first.stderr
    # another iteration limit: the registrar is warmed up again (another key), on the same kernels, compiled
    # already (in this process, or loaded from numba's cache): nothing compiles
    done = run_main("run", f"{SCANS}bun045", f"{SCANS}bun000", "--sampler", "random(n=1000)",
                    "--registrar", "icp(max_iterations=13)")
    assert done.returncode == 0, done.stderr
    warm = next(line for line in done.stdout.splitlines() if "warm-up before timing" in line)
    assert "(loaded from cache)" in warm and "compiled" not in warm, warm
    assert "compiling" not in done.stderr and "compiled" not in done.stderr, done.stderr


def test_a_watch_tells_compiling_from_loading():
    """numba's "numba:compile" event: fired for a real compilation, not for a signature already there."""
    said = []

    class Kernel:
        def __init__(self, n):
            self.n = n

        def __repr__(self):
            return f"Kernel({self.n})"

        def warm_up(self):
            self.n = jitted(self.n)

    def add(n):
        return n + 1

    jitted = numba.njit(add)  # no cache: compiled here, once
    with warmup.watch(lambda estimate, measured: said.append(estimate)) as cold:
        warmup.warm_up(Kernel(1))
    assert cold.warmed == 1 and cold.compiled >= 1 and len(said) == 1
    with warmup.watch(lambda estimate, measured: said.append(estimate)) as warm:
        warmup.warm_up(Kernel(2))  # another key: warmed up again, the signature already compiled
    assert warm.warmed == 1 and warm.compiled == 0 and len(said) == 1
    assert warmup.warmed_line(warm.seconds, warm.compiled).startswith("kernels loaded from cache in ")
    assert warmup.warmed_line(2.5, 3) == "kernels compiled in 2.5 s (cached for later runs)"


def test_the_last_compile_time_is_kept_beside_numbas_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert warmup.Watch("a pipeline").estimate() == (warmup.TYPICAL_COMPILE_S, False)
    warmup.remember_compile_s("a pipeline", 12.3)
    assert json.loads((tmp_path / warmup.TIMES_FILE).read_text())  # beside the cache
    assert warmup.Watch("a pipeline").estimate() == (12.3, True)
    assert warmup.Watch("another").estimate() == (warmup.TYPICAL_COMPILE_S, False)
    line = warmup.compiling_line(*warmup.Watch("a pipeline").estimate())
    assert line == ("compiling regpipe's kernels once for this machine (about 12 s, as measured here last time; "
                    "later runs load them from the cache)")
    (tmp_path / warmup.TIMES_FILE).write_text("not json")  # unreadable: the typical figure, no error
    assert warmup.Watch("a pipeline").estimate() == (warmup.TYPICAL_COMPILE_S, False)


def test_the_bench_progress_says_so_while_compiling(monkeypatch, capfd):
    monkeypatch.setenv("TTY_COMPATIBLE", "1")  # rich takes stdout for a terminal: the bar is drawn
    with runner._Progress(3, True) as bar:
        assert bar.progress.console.is_terminal
        bar.note(warmup.compiling_line(50.0, False), True)
        assert bar.progress.tasks[0].description == "compiling kernels"
        bar.note(warmup.warmed_line(48.0, 10), False)
        assert bar.progress.tasks[0].description == "bench"
    out = capfd.readouterr().out
    assert "compiling regpipe's kernels once for this machine (about 50 s" in out
    assert "kernels compiled in 48.0 s" in out
    with runner._Progress(3, False) as bar:  # --no-progress: the lines still, plain
        bar.note("kernels loaded from cache in 0.4 s", False)
    assert capfd.readouterr().out == "kernels loaded from cache in 0.4 s\n"


BENCH = """
[bench]
trials = 1
[[problems]]
name = "bunny"
dataset = "stanford-bunny"
base_sampler = "random(n=300)"
rotation_deg = 5
[pipelines.icp]
index = "kdtree"
registrar = "icp(max_iterations=3)"
"""
RUN = ("run", f"{SCANS}bun045", f"{SCANS}bun000", "--sampler", "random(n=2000)", "--index", "kdtree",
       "--registrar", "icp(max_iterations=4)")


@pytest.fixture(scope="module")
def cold(tmp_path_factory):
    """`regpipe run --json` and `regpipe bench` (no terminal), each in a fresh process on an empty NUMBA_CACHE_DIR
    of its own, side by side; then each again on its now warm cache."""
    folder = tmp_path_factory.mktemp("cold")
    (folder / "c.toml").write_text(BENCH)
    env = {"run": {"NUMBA_CACHE_DIR": str(folder / "run-cache"), "COLUMNS": "80"},
           "bench": {"NUMBA_CACHE_DIR": str(folder / "bench-cache"), "COLUMNS": "80"}}
    commands = {"run": cli(*RUN, "--json", env=env["run"]),
                "bench": cli("bench", str(folder / "c.toml"), "--out", str(folder / "o1"), "--workers", "1",
                             env=env["bench"])}
    first = run_all(commands, timeout=900)
    again = {"run": run_cli(*RUN, env=env["run"]),
             "bench": run_cli("bench", str(folder / "c.toml"), "--out", str(folder / "o2"), "--workers", "1",
                              env=env["bench"])}
    return folder, first, again


@pytest.mark.slow  # compiles on an empty cache (about 20 s)
def test_a_cold_run_says_it_compiles_on_stderr_and_json_stays_clean(cold):
    folder, first, again = cold
    done = first["run"]
    assert done.returncode == 0, done.stderr
    json.loads(done.stdout)  # stdout: the record alone
    lines = done.stderr.splitlines()
    assert lines[0] == ("regpipe: compiling regpipe's kernels once for this machine (about 3 s on two cores for "
                        "the default pipeline; later runs load them from the cache)"), done.stderr
    assert lines[1].startswith("regpipe: kernels compiled in ") and len(lines) == 2, done.stderr
    assert json.loads((folder / "run-cache" / warmup.TIMES_FILE).read_text())  # kept for the next estimate
    warm = again["run"]
    assert warm.returncode == 0 and warm.stderr == "", warm.stderr  # loaded: said in the table only
    row = next(line for line in warm.stdout.splitlines() if "warm-up before timing" in line)
    assert "(loaded from cache)" in row, warm.stdout


@pytest.mark.slow  # compiles on an empty cache (about 20 s)
def test_a_cold_sweep_says_it_compiles_without_a_terminal(cold):
    _, first, again = cold
    done = first["bench"]
    assert done.returncode == 0 and done.stderr == "", done.stderr
    lines = done.stdout.splitlines()
    compiling = next(i for i, line in enumerate(lines) if line.startswith("compiling regpipe's kernels"))
    assert "(about 3 s on two cores for the default pipeline; later runs load them from the cache)" in lines[compiling]
    assert lines[compiling + 1].startswith("kernels compiled in "), done.stdout
    warm = again["bench"]
    assert warm.returncode == 0 and warm.stderr == "", warm.stderr
    assert "compiling" not in warm.stdout and "kernels loaded from cache in " in warm.stdout, warm.stdout


# --------------------------------------------------------------------------- the browser test's skip, said at the end

def _conftest():
    spec = importlib.util.spec_from_file_location("regpipe_tests_conftest", Path(__file__).with_name("conftest.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Reporter:
    def __init__(self, skipped):
        self.stats, self.lines = {"skipped": skipped}, []

    def write_line(self, line, **markup):
        self.lines.append(line)


def test_a_skipped_browser_test_ends_the_run_with_a_warning():
    hook = _conftest().pytest_terminal_summary
    reason = "no Chromium on this machine: set REGPIPE_CHROMIUM to a Chromium binary"
    skipped = pytest.TestReport("tests/test_report.py::test_the_report_works_in_headless_chromium", ("", 0, ""),
                                {}, "skipped", ("tests/test_report.py", 144, f"Skipped: {reason}"), "call")
    other = pytest.TestReport("tests/test_x.py::test_y", ("", 0, ""), {}, "skipped", ("x", 1, "Skipped: z"), "setup")
    reporter = Reporter([other, skipped])
    hook(reporter, 0, None)
    assert reporter.lines == [f"WARNING: the browser test of report.html was skipped: {reason}"]
    quiet = Reporter([other])
    hook(quiet, 0, None)
    assert quiet.lines == []


@pytest.mark.slow  # a pytest run of its own
def test_the_warning_is_the_end_of_a_real_pytest_run(tmp_path):
    tests = tmp_path / "tests"
    tests.mkdir()
    shutil.copy(Path(__file__).with_name("conftest.py"), tests / "conftest.py")
    (tests / "test_report.py").write_text(textwrap.dedent("""
        import pytest

        def test_the_report_works_in_headless_chromium():
            pytest.skip("no Chromium on this machine")
    """))
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", str(tmp_path),
                           "-c", os.devnull, str(tests)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.rstrip("\n").splitlines()
    warning = "WARNING: the browser test of report.html was skipped: no Chromium on this machine"
    assert warning in lines and lines.index(warning) >= len(lines) - 3, done.stdout
