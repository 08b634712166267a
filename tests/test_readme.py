"""The README's commands are the ones CI runs, and its Python example works."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()


def bash_blocks():
    return [block.strip() for block in re.findall(r"```bash\n(.*?)```", README, re.S)]


def test_readme_states_exactly_three_commands_and_ci_runs_two_of_them():
    blocks = bash_blocks()
    assert len(blocks) == 3 and all("\n" not in b for b in blocks)
    install, main_job, tests = blocks
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.startswith("#") and not line.startswith(("set ", "cd "))]
    # before them only the system packages pip cannot give (.ci/install-chromium: the browser test's Chromium)
    assert ci == ["bash .ci/install-chromium", install, tests]
    assert main_job.startswith("regpipe ")


def test_python_examples_run_and_register():
    aligned, composed = re.findall(r"```python\n(.*?)```", README, re.S)[:2]
    namespace = {}
    exec(compile(aligned, "README.md", "exec"), namespace)  # arrays in, typed components, the coarse stage
    report = namespace["report"]
    assert report.error.rotation_deg < 0.5 and len(report.history_rows()) == len(report.result.history) > 1
    namespace = {}
    exec(compile(composed, "README.md", "exec"), namespace)
    report = namespace["report"]
    assert report.error.rotation_deg < 0.1  # independent voxel samples of source and target: not exact


@pytest.mark.slow  # every example script in a process of its own
def test_examples_run():
    for script in sorted((ROOT / "examples").glob("*.py")):
        done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{script.name}: {done.stderr}"
        assert done.stdout.strip()


def run_examples():
    """Each indented ``regpipe run`` command of the README with the verdict line shown under it."""
    lines = README.splitlines()
    out = []
    for i, line in enumerate(lines):
        if line.startswith("    regpipe run "):
            verdict = next(v.strip() for v in lines[i + 1:] if v.startswith("    ") and v.strip())
            out.append((shlex.split(line.strip())[1:], verdict))
    return out


def test_readme_shows_its_run_examples_with_their_verdicts():
    examples = run_examples()
    assert len(examples) >= 2
    assert all(verdict.startswith(("OK: ", "FAILED: ")) for _, verdict in examples)


@pytest.mark.parametrize("args, verdict", run_examples(), ids=lambda v: v if isinstance(v, str) else " ".join(v)[:60])
def test_readme_run_example_ends_as_shown(run_main, args, verdict):
    done = run_main(*args)
    assert done.returncode == 0, done.stderr
    printed = next(line for line in done.stdout.splitlines() if line.startswith(("OK: ", "FAILED: ")))
    assert printed.split(":")[0] == verdict.split(":")[0], printed
    shown, got = (float(re.search(r"rotation error ([0-9.e+-]+) deg", text).group(1)) for text in (verdict, printed))
    # the same run on another machine may sum in another order: the figure, not its last digit
    assert got == pytest.approx(shown, rel=0.2, abs=0.01), printed
