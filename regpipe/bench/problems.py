"""Problem generators: a (source, target, ground truth, initial guess) per trial.

``synthetic``: the target is the source moved by a rigid motion about the
source's centroid (random axis, angle drawn from the range, translation of the
given fraction of the diagonal in a random direction), then degraded: each cloud
cropped by its own random plane to keep ``overlap`` of its points, thinned with
a density gradient along a random direction, Gaussian noise and uniform
outliers added to the target.

``scan-pairs``: two real Bunny scans in their own scanner frames, with the
bun.conf pose between them; the start is the identity, optionally perturbed.
"""

from __future__ import annotations

import functools
from pathlib import Path

import attrs
import numpy as np

from regpipe import datasets
from regpipe.bench.config import ScanPair, Synthetic
from regpipe.cloud import PointCloud
from regpipe.io import read_cloud
from regpipe.transform import RigidTransform


@attrs.frozen
class Problem:
    source: PointCloud
    target: PointCloud
    truth: RigidTransform  # maps source points into the target frame
    initial: RigidTransform
    initial_rotation_deg: float  # angle of the motion the registrar has to undo


@functools.lru_cache(maxsize=8)
def load_cloud(name_or_path: str, base_sampler: str | None = None) -> PointCloud:
    """A dataset name from the registry, or a file path; optionally resampled once (seed 0, same for all trials)."""
    if name_or_path in datasets.DATASETS:
        cloud = datasets.load(name_or_path)
    else:
        cloud = read_cloud(Path(name_or_path))
    if base_sampler is not None:
        from regpipe.registry import default_registry

        sampler = default_registry().create("sampler", base_sampler, where="base_sampler")
        cloud = sampler.sample(cloud, np.random.default_rng(0))
    return cloud


def random_motion(rng: np.random.Generator, angle_range, translation_range, scale: float, centre) -> RigidTransform:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(*angle_range))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    shift = rng.uniform(*translation_range) * scale * direction
    about = RigidTransform.from_rotation_translation(np.eye(3), centre)
    motion = RigidTransform.from_rotvec(axis * angle, shift)
    return about @ motion @ about.inverse()


def _crop(points: np.ndarray, keep: float, rng: np.random.Generator) -> np.ndarray:
    """Rows on one side of a random plane, keeping the given fraction."""
    if keep >= 1.0:
        return np.arange(len(points))
    normal = rng.normal(size=3)
    height = points @ normal
    return np.flatnonzero(height <= np.quantile(height, keep))


def _thin(points: np.ndarray, gradient: float, rng: np.random.Generator) -> np.ndarray:
    """Rows kept with a probability falling linearly from 1 to 1 - gradient along a random direction."""
    if gradient <= 0.0:
        return np.arange(len(points))
    direction = rng.normal(size=3)
    height = points @ direction
    span = np.ptp(height) or 1.0
    keep_probability = 1.0 - gradient * (height - height.min()) / span
    return np.flatnonzero(rng.random(len(points)) < keep_probability)


def _degrade(cloud: PointCloud, problem: Synthetic, rng: np.random.Generator) -> PointCloud:
    rows = _crop(cloud.points, problem.overlap, rng)
    cloud = cloud.select(rows)
    return cloud.select(_thin(cloud.points, problem.density_gradient, rng))


def make_synthetic(problem: Synthetic, rng: np.random.Generator) -> Problem:
    base = load_cloud(problem.dataset, problem.base_sampler)
    diagonal = base.diagonal
    truth = random_motion(rng, problem.rotation_deg, problem.translation_rel, diagonal, base.points.mean(axis=0))
    source = _degrade(base, problem, rng)
    target = _degrade(base, problem, rng).transformed(truth)
    points = target.points
    if problem.noise_rel > 0:
        points = points + rng.normal(scale=problem.noise_rel * diagonal, size=points.shape)
    if problem.outliers > 0:
        count = int(round(problem.outliers * len(points) / (1.0 - problem.outliers)))
        low, high = points.min(axis=0), points.max(axis=0)
        points = np.vstack([points, rng.uniform(low, high, size=(count, 3))])
    if points is not target.points:
        target = PointCloud(points)
    return Problem(source, target, truth, RigidTransform.identity(), truth.angle_deg)


def make_scan_pair(problem: ScanPair, rng: np.random.Generator) -> Problem:
    source = load_cloud(f"stanford-bunny-scans/{problem.source}")
    target = load_cloud(f"stanford-bunny-scans/{problem.target}")
    truth = datasets.relative_pose(problem.source, problem.target)
    initial = RigidTransform.identity()
    if problem.init_rotation_deg[1] > 0 or problem.init_translation_rel[1] > 0:
        initial = random_motion(rng, problem.init_rotation_deg, problem.init_translation_rel, target.diagonal,
                                target.points.mean(axis=0))
    return Problem(source, target, truth, initial, (initial @ truth.inverse()).angle_deg)


def make_problem(problem: Synthetic | ScanPair, rng: np.random.Generator) -> Problem:
    return make_synthetic(problem, rng) if isinstance(problem, Synthetic) else make_scan_pair(problem, rng)
