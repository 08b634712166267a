"""Reading and writing clouds, the format named by the file's suffix; every write is atomic.

FORMATS is the registry: one row per format, naming its suffixes, its reader and its writer.  read_cloud and
write_cloud look a suffix up there, and the error for an unknown one lists the suffixes it holds.  To add a format,
write a module with ``read(path) -> PointCloud`` and ``write(path, cloud)`` (bounded as common.py's helpers bound
the others: read no more than the file can hold, refuse what a header promises beyond it; import a heavy library
inside the functions that need it, as las.py imports laspy, so that importing regpipe stays cheap) and add its row.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import attrs

from regpipe.cloud import PointCloud
from regpipe.errors import InputError, reason
from regpipe.io import kitti, las, npy, pcd, ply, text, vtk
from regpipe.io.common import MAX_LINE
from regpipe.io.las import write_las
from regpipe.io.pcd import PCD_DATA, write_pcd
from regpipe.io.ply import write_ply

__all__ = ["FORMATS", "Format", "LAS_SUFFIXES", "MAX_LINE", "PCD_DATA", "SUFFIXES", "TEXT_SUFFIXES", "format_for",
           "read_cloud", "write_cloud", "write_las", "write_pcd", "write_ply"]


def _suffixes(instance, attribute, value: tuple[str, ...]) -> None:
    if not value or not all(isinstance(s, str) and s.startswith(".") and s == s.lower() and len(s) > 1 for s in value):
        raise ValueError(f"a format's suffixes are lower-case names starting with '.', got {value!r}")


@attrs.frozen
class Format:
    """One file format: the suffixes that name it (lower case, with the dot), how to read and write it, and one
    line saying what it holds.  ``read(path)`` returns a PointCloud; ``write(path, cloud)`` writes one atomically;
    both raise InputError naming the file."""

    suffixes: tuple[str, ...] = attrs.field(converter=tuple, validator=_suffixes)
    read: Callable[[Path], PointCloud]
    write: Callable[[Path, PointCloud], None]
    description: str


FORMATS: tuple[Format, ...] = (
    Format((".ply",), ply.read_ply, ply.write_ply,
           "PLY (plyfile): x y z, normals nx ny nz, faces (polygons split into triangles); written binary, float64"),
    Format((".pcd",), pcd.read_pcd, pcd.write_pcd,
           "PCD (PCL): ascii, binary or binary_compressed; x y z, normal_x normal_y normal_z (either case); "
           "written binary, F 8"),
    Format((".las", ".laz"), las.read_las, las.write_las,
           "LAS 1.4 / LAZ (laspy, lazrs): coordinates as integers times a decimal scale; normals as extra dimensions"),
    Format((".npy",), npy.read_npy, npy.write_npy,
           "NumPy array: N x 3 (x y z) or N x 6 (x y z nx ny nz)"),
    Format((".xyz", ".txt", ".csv", ".pts", ".asc"), text.read_text, text.write_text,
           "text, one point per line: x y z first, or columns a header row names (x y z, nx ny nz found by name), "
           "other columns unused; .csv written with a header row, .pts after a point count"),
    Format((".vtk",), vtk.read_vtk, vtk.write_vtk,
           "legacy VTK (libpointmatcher): POINTS of POLYDATA / UNSTRUCTURED_GRID / STRUCTURED_GRID, ASCII or "
           "BINARY, POINT_DATA NORMALS; written ASCII, doubles"),
    Format((".bin",), kitti.read_kitti, kitti.write_kitti,
           "KITTI velodyne scan: float32 x y z reflectance records, no header; written float32, reflectance 0"),
)

_BY_SUFFIX = {suffix: fmt for fmt in FORMATS for suffix in fmt.suffixes}
SUFFIXES = frozenset(_BY_SUFFIX)
LAS_SUFFIXES = frozenset(_BY_SUFFIX[".las"].suffixes)
TEXT_SUFFIXES = frozenset(_BY_SUFFIX[".xyz"].suffixes)


def format_for(path: str | os.PathLike) -> Format:
    """The format a file's suffix names (case aside); an unknown suffix is an InputError listing the known ones."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        return _BY_SUFFIX[suffix]
    except KeyError:
        raise InputError(f"{path}: unknown cloud format {suffix or '(no suffix)'!r}; "
                         f"known: {', '.join(sorted(SUFFIXES))}") from None


def read_cloud(path: str | os.PathLike) -> PointCloud:
    """Read a cloud; the format comes from the suffix.  Errors name the file."""
    path = Path(path)
    fmt = format_for(path)
    try:
        if path.is_dir():
            raise InputError(f"{path}: is a directory, not a file")
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if path.stat().st_size == 0:
            raise InputError(f"{path}: the file is empty")
        return fmt.read(path)
    except InputError:
        raise
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except Exception as exc:  # any parser failure on a bad file is the file's fault
        raise InputError(f"{path}: cannot read ({reason(exc)})") from None


def write_cloud(path: str | os.PathLike, cloud: PointCloud) -> None:
    """Write a cloud in the format its suffix names: PLY and PCD (binary), LAS/LAZ, .npy, or text (.csv with a header).

    Text and .npy hold x y z, then nx ny nz when the cloud has normals (.pts: x y z
    after the point count); only PLY keeps faces.  LAS quantises coordinates (see write_las).
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: cannot write: it is a directory")
    format_for(path).write(path, cloud)
