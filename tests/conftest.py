import logging
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import regpipe
from regpipe.testing import moved_bunny_files

TESTS = Path(__file__).parent
TESTPLUGIN = TESTS / "plugins" / "regpipe-testplugin"
#: The browser test of report.html (tests/test_report.py): a skip of it is said again at the end of the run.
BROWSER_TEST = "test_report.py::test_the_report_works_in_headless_chromium"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """A last line when the browser test of report.html was skipped (no Chromium, no Playwright): a warning, not a
    failure, so that `.ci/run` (which ends with this run) ends by saying what it did not check."""
    for report in terminalreporter.stats.get("skipped", []):
        if not report.nodeid.split("[")[0].endswith(BROWSER_TEST):
            continue
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        reason = reason.removeprefix("Skipped: ")
        terminalreporter.write_line(f"WARNING: the browser test of report.html was skipped: {reason}",
                                    yellow=True, bold=True)


@pytest.fixture(scope="session")
def bunny() -> regpipe.PointCloud:
    return regpipe.datasets.load("stanford-bunny")


@pytest.fixture(scope="session")
def moved_bunny(tmp_path_factory):
    """The bunny moved by a known 15 degree transform, and that transform, as files (moved.ply, truth.txt)."""
    folder = tmp_path_factory.mktemp("moved")
    truth, _, _ = moved_bunny_files(folder, 15.0, 0.02, seed=1, target="moved.ply")
    return folder, truth


@pytest.fixture(scope="session")
def testplugin_path(tmp_path_factory) -> Path:
    """regpipe-testplugin really installed (pip install --target) into a folder of its own."""
    target = tmp_path_factory.mktemp("site")
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target), str(TESTPLUGIN)]
    subprocess.run(command, check=True, capture_output=True, text=True)
    return target


@pytest.fixture
def run_main(capfd, monkeypatch):
    """``regpipe ARGS`` in this process, through the entry point ``regpipe.cli.main(argv)``: a CompletedProcess of
    its exit status and what it wrote to stdout and stderr (file descriptors 1 and 2, so native code's writes too).

    For the checks a subprocess proves nothing more for: usage and input errors (exit 2, one line on stderr).
    Inside, stderr gets what a fresh ``regpipe`` process would print there: Python's default warning filters
    apply (not pytest's) and the warnings shown are added as Python prints them, and log records of WARNING and
    above reach logging's last-resort handler (pytest's own handlers are set aside).  ``cwd``: the folder to run
    in.  What needs a process of its own
    (signals, the console script, stdout purity of --json, plugin selection through the environment, import
    counts) runs ``regpipe.testing.run_cli``.
    """

    def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
        from regpipe.cli import main  # at call time: a module that fails to import fails its tests, not collection

        if cwd is not None:
            monkeypatch.chdir(cwd)
        capfd.readouterr()  # what came before is not this command's
        root = logging.getLogger()
        handlers, root.handlers = root.handlers, []  # no handler: records go to logging.lastResort (stderr)
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.resetwarnings()  # Python's own defaults, not pytest's
                for category in (ResourceWarning, ImportWarning, PendingDeprecationWarning, DeprecationWarning):
                    warnings.filterwarnings("ignore", category=category)
                warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
                code = main(list(args))
        finally:
            root.handlers = handlers
        out, err = capfd.readouterr()
        err += "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line) for w in caught)
        return subprocess.CompletedProcess(["regpipe", *args], code, out, err)

    return run
