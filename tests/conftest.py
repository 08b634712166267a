import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import regpipe

TESTS = Path(__file__).parent
TESTPLUGIN = TESTS / "plugins" / "regpipe-testplugin"


@pytest.fixture(scope="session")
def bunny() -> regpipe.PointCloud:
    return regpipe.datasets.load("stanford-bunny")


def moved(angle_deg: float, translation_fraction: float, diagonal: float, seed: int = 1) -> regpipe.RigidTransform:
    """A rigid motion by a given angle about a random axis and translation of a fraction of the diagonal."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    return regpipe.RigidTransform.from_rotvec(
        axis / np.linalg.norm(axis) * np.deg2rad(angle_deg),
        translation_fraction * diagonal * direction / np.linalg.norm(direction),
    )


@pytest.fixture(scope="session")
def moved_bunny(tmp_path_factory):
    """The bunny moved by a known 15 degree transform, and that transform, as files (moved.ply, truth.txt)."""
    folder = tmp_path_factory.mktemp("moved")
    bunny = regpipe.datasets.load("stanford-bunny")
    truth = moved(15.0, 0.02, bunny.diagonal)
    regpipe.write_ply(folder / "moved.ply", bunny.transformed(truth))
    truth.save(folder / "truth.txt")
    return folder, truth


@pytest.fixture(scope="session")
def testplugin_path(tmp_path_factory) -> Path:
    """regpipe-testplugin really installed (pip install --target) into a folder of its own."""
    target = tmp_path_factory.mktemp("site")
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target), str(TESTPLUGIN)]
    subprocess.run(command, check=True, capture_output=True, text=True)
    return target


def run_cli(*args: str, env: dict | None = None, cwd=None) -> subprocess.CompletedProcess:
    """Run the regpipe CLI in a subprocess; returns the completed process (never raises on status)."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "regpipe", *args], capture_output=True, text=True, env=full_env, cwd=cwd, timeout=300
    )
