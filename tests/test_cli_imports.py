"""`regpipe run` loads nothing of the bench: regpipe.bench is imported inside `regpipe bench` and `regpipe report` only."""

import json
import subprocess
import sys

SCANS = "dataset:stanford-bunny-scans/"

# in a fresh process: what one `regpipe run` (as text and as --json, with ground truth) leaves in sys.modules
PROGRAM = f"""
import contextlib, io, json, sys
from regpipe.cli import main
args = ["run", "{SCANS}bun045", "{SCANS}bun000", "--sampler", "random(n=2000)", "--registrar", "icp(max_iterations=3)"]
with contextlib.redirect_stdout(io.StringIO()) as out:
    codes = [main(args), main([*args, "--json"])]
print(json.dumps({{"codes": codes, "verdict": "deg off" in out.getvalue(),
                   "modules": sorted(m for m in sys.modules if m == "regpipe" or m.startswith("regpipe."))}}))
"""


def test_regpipe_run_imports_nothing_from_the_bench():
    done = subprocess.run([sys.executable, "-c", PROGRAM], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout.splitlines()[-1])
    assert found["codes"] == [0, 0] and found["verdict"]  # it ran, judged by the scans' ground truth
    assert "regpipe.cli.run" in found["modules"]
    bench = [m for m in found["modules"] if m == "regpipe.bench" or m.startswith("regpipe.bench.")]
    assert not bench, f"`regpipe run` imported {', '.join(bench)}"


# what `import regpipe` and `regpipe --help` leave in sys.modules: none of the heavy libraries a command may need
LIGHT = """
import contextlib, io, json, sys
import regpipe
after_import = sorted(sys.modules)
from regpipe.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main(["--help"])
    except SystemExit:
        pass
print(json.dumps({"import": after_import, "help": sorted(sys.modules)}))
"""
HEAVY = ("numba", "scipy", "matplotlib", "pluggy", "rich", "plyfile", "laspy", "open3d")


def test_import_regpipe_and_the_help_load_no_heavy_library():
    done = subprocess.run([sys.executable, "-c", LIGHT], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout.splitlines()[-1])
    for when, modules in found.items():
        heavy = sorted({m.split(".")[0] for m in modules} & set(HEAVY))
        assert not heavy, f"{when} loaded {', '.join(heavy)}"
    done = subprocess.run([sys.executable, "-c", "import regpipe; regpipe.Pipeline; import sys; "
                           "print('numba' in sys.modules)"], capture_output=True, text=True, timeout=300)
    assert done.stdout.split() == ["True"], done.stderr  # and a name used is loaded on first use


def test_submodules_are_attributes_when_first_used():
    """Lazy names keep what an eager import gave: regpipe.io, regpipe.metrics, regpipe.kit.warmup as attributes."""
    program = ("import regpipe; print(regpipe.io.read_cloud.__name__, regpipe.metrics.pose_error.__name__, "
               "regpipe.kit.warmup.warm_up.__name__, hasattr(regpipe, 'no_such_name'))")
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=300)
    assert done.stdout.split() == ["read_cloud", "pose_error", "warm_up", "False"], done.stderr
