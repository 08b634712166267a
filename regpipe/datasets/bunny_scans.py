"""The ten Stanford Bunny range scans and their ground-truth poses (bun.conf).

bun.conf lines read ``bmesh FILE tx ty tz qx qy qz qw`` and mean
``x_world = R(q)^T x_scan + t``: scipy's ``Rotation.from_quat(q).inv()``.
The world frame is bun000's scanner frame, which bun_zipper.ply shares.
"""

from __future__ import annotations

import functools
import itertools
from importlib import resources
from pathlib import Path

from regpipe.errors import DatasetError
from regpipe.io import read_cloud
from regpipe.metrics import overlap
from regpipe.transform import RigidTransform

#: Scan name -> number of points.
SCANS = {
    "bun000": 40256, "bun045": 40097, "bun090": 30379, "bun180": 40251, "bun270": 31701,
    "bun315": 35336, "chin": 37738, "ear_back": 32193, "top2": 38298, "top3": 36023,
}


def scans_folder() -> Path:
    return Path(str(resources.files("regpipe.datasets") / "data" / "stanford" / "bunny" / "data"))


def scan_file(scan: str) -> Path:
    """The bundled PLY of one scan (``stanford-bunny-scans/<scan>``)."""
    if scan not in SCANS:
        raise DatasetError(f"unknown bunny scan {scan!r}; known: {', '.join(SCANS)}")
    return scans_folder() / f"{scan}.ply"


def parse_conf(text: str) -> dict[str, RigidTransform]:
    """Scan name (without .ply) -> pose mapping scan points into the world frame."""
    poses = {}
    for number, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields or fields[0] != "bmesh":
            continue
        if len(fields) != 9:
            raise DatasetError(f"bun.conf line {number}: expected 'bmesh FILE tx ty tz qx qy qz qw'")
        translation = [float(v) for v in fields[2:5]]
        from scipy.spatial.transform import Rotation  # here: a third of a second to import

        rotation = Rotation.from_quat([float(v) for v in fields[5:9]]).inv()
        poses[Path(fields[1]).stem] = RigidTransform.from_rotation_translation(rotation.as_matrix(), translation)
    return poses


@functools.lru_cache(maxsize=1)
def poses() -> dict[str, RigidTransform]:
    return parse_conf((scans_folder() / "bun.conf").read_text())


def scan_pose(scan: str) -> RigidTransform:
    """Pose of one scan: maps its points into the common (bun000) frame."""
    try:
        return poses()[scan]
    except KeyError:
        raise DatasetError(f"unknown bunny scan {scan!r}; known: {', '.join(SCANS)}") from None


def relative_pose(source: str, target: str) -> RigidTransform:
    """Ground truth mapping points of scan ``source`` into the frame of scan ``target``."""
    return scan_pose(target).inverse() @ scan_pose(source)


@functools.lru_cache(maxsize=None)
def pair_overlap(source: str, target: str) -> float:
    """How much of scan ``source`` scan ``target`` sees under bun.conf (regpipe.metrics.overlap)."""
    return overlap(read_cloud(scan_file(source)).points, read_cloud(scan_file(target)).points,
                   relative_pose(source, target))


def pairs_by_overlap(minimum: float) -> list[tuple[str, str]]:
    """The unordered scan pairs, in SCANS order (source first), whose overlap is at least ``minimum``.

    23 of the 45 pairs overlap by at least 0.3.
    """
    return [(a, b) for a, b in itertools.combinations(SCANS, 2) if pair_overlap(a, b) >= minimum]
