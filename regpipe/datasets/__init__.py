"""Named datasets: the bundled Stanford Bunny, and larger Stanford models found or fetched.

Lookup order for files that are not bundled: the folder named by
``REGPIPE_DATA_DIR`` (laid out like the Stanford repository: ``bunny/``,
``dragon_recon/``, ``armadillo/``), then the cache (``REGPIPE_CACHE_DIR``,
default ``~/.cache/regpipe``).  ``fetch`` downloads into the cache after
checking the pinned sha256.
"""

from __future__ import annotations

import os
from pathlib import Path

import attrs

from regpipe.cloud import PointCloud
from regpipe.datasets import bunny_scans
from regpipe.datasets.download import Download, fetch as _fetch, sha256_of
from regpipe.errors import DatasetError
from regpipe.io import read_cloud
from regpipe.transform import RigidTransform

DATA_DIR_ENV = "REGPIPE_DATA_DIR"
CACHE_DIR_ENV = "REGPIPE_CACHE_DIR"
BUNDLED = Path(__file__).parent / "data" / "stanford"
STANFORD = "http://graphics.stanford.edu/pub/3Dscanrep"


@attrs.frozen
class Dataset:
    """One named cloud: a file at ``path`` under the Stanford layout."""

    name: str
    description: str
    path: str  # relative to the bundled folder, REGPIPE_DATA_DIR or the cache
    points: int | None = None
    bundled: bool = False
    sha256: tuple[str, ...] = attrs.field(default=(), converter=tuple)  # accepted hashes of the file
    download: Download | None = None


_BUNNY = "Stanford Bunny"
DATASETS: dict[str, Dataset] = {
    "stanford-bunny": Dataset(
        "stanford-bunny", f"{_BUNNY}, zipper reconstruction (mesh)", "bunny/reconstruction/bun_zipper.ply",
        35947, bundled=True,
    ),
    **{
        f"stanford-bunny-scans/{scan}": Dataset(
            f"stanford-bunny-scans/{scan}", f"{_BUNNY} range scan {scan} (pose in bun.conf)",
            f"bunny/data/{scan}.ply", count, bundled=True,
        )
        for scan, count in bunny_scans.SCANS.items()
    },
    "stanford-dragon": Dataset(
        "stanford-dragon", "Stanford Dragon, vrip reconstruction, full resolution (mesh)",
        "dragon_recon/dragon_vrip.ply", 437645,
        # the binary little-endian copy, and the original ASCII file as Stanford distributes it
        sha256=(
            "0b5d5bebeb72cd44d3baab00d9a949481d1acafa2ddaaa4d65740ce396d4c0a1",
            "fea87ff48f2aba22fb53e7b67c3ff3f7b8c2a3b3a0653af62c48bba67c6d5744",
        ),
        download=Download(
            f"{STANFORD}/dragon/dragon_recon.tar.gz", archive="tar.gz", member="dragon_recon/dragon_vrip.ply",
            sha256="fea87ff48f2aba22fb53e7b67c3ff3f7b8c2a3b3a0653af62c48bba67c6d5744",
        ),
    ),
    "stanford-armadillo": Dataset(
        "stanford-armadillo", "Stanford Armadillo, vrip reconstruction, full resolution (mesh)",
        "armadillo/Armadillo.ply", 172974,
        download=Download(
            f"{STANFORD}/armadillo/Armadillo.ply.gz", archive="gz",
            archive_sha256="8b9b56cc36e66d54429b1e1e75bd89e833645bfe0dc7c1afd1205877a7356a3f",
        ),
    ),
    "stanford-armadillo-remesh": Dataset(
        "stanford-armadillo-remesh", "Armadillo, remeshed at lower resolution, about unit size (mesh)",
        "armadillo/armadillo_remesh.ply", 14587,
        sha256=("308a6ab90fe74d4a20cfb881a6b7a41dbd3e066687ecc006a94d5bf659d8660e",),
    ),
}


def data_dir() -> Path | None:
    value = os.environ.get(DATA_DIR_ENV)
    return Path(value) if value else None


def cache_dir() -> Path:
    value = os.environ.get(CACHE_DIR_ENV)
    if value:
        return Path(value)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "regpipe"


def get(name: str) -> Dataset:
    try:
        return DATASETS[name]
    except KeyError:
        raise DatasetError(f"unknown dataset {name!r}; known datasets: {', '.join(DATASETS)}") from None


def locate(dataset: Dataset) -> Path | None:
    """Where the dataset's file is on this machine, or None."""
    candidates = [BUNDLED / dataset.path] if dataset.bundled else []
    if data_dir() is not None:
        candidates.append(data_dir() / dataset.path)
    candidates.append(cache_dir() / dataset.path)
    return next((path for path in candidates if path.is_file()), None)


def path(name: str, *, download: bool = False, progress: bool = False) -> Path:
    """Path of a dataset's file, fetching it into the cache if asked to."""
    dataset = get(name)
    found = locate(dataset)
    if found is None:
        if not download or dataset.download is None:
            where = f"under ${DATA_DIR_ENV} ({data_dir()})" if data_dir() else f"under a folder named by ${DATA_DIR_ENV}"
            how = f", or run `regpipe datasets fetch {name}`" if dataset.download else ""
            raise DatasetError(f"dataset {name!r} is not on this machine: put {dataset.path} {where}{how}")
        return _fetch(dataset.download, cache_dir() / dataset.path, progress=progress)
    if dataset.sha256 and not found.is_relative_to(BUNDLED) and sha256_of(found) not in dataset.sha256:
        raise DatasetError(f"{found}: sha256 does not match any known copy of {name!r}")
    return found


def load(name: str, *, download: bool = False) -> PointCloud:
    return read_cloud(path(name, download=download))


def bunny_scan_name(name: str) -> str | None:
    """The scan name of a 'stanford-bunny-scans/<scan>' dataset, else None."""
    prefix = "stanford-bunny-scans/"
    return name[len(prefix):] if name.startswith(prefix) else None


def _world_pose(name: str) -> RigidTransform | None:
    """Pose into the Bunny world frame (bun000's), for the datasets that have one."""
    if name == "stanford-bunny":
        return RigidTransform.identity()
    scan = bunny_scan_name(name)
    return None if scan is None else bunny_scans.scan_pose(scan)


def ground_truth(source: str, target: str) -> RigidTransform | None:
    """Known transform from dataset ``source`` into the frame of ``target`` (Bunny scans and mesh), else None."""
    a, b = _world_pose(source), _world_pose(target)
    if a is None or b is None:
        return None
    return b.inverse() @ a


scan_pose = bunny_scans.scan_pose
relative_pose = bunny_scans.relative_pose
