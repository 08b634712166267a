"""Reading and writing clouds: PLY (ascii or binary, via plyfile), XYZ/CSV text, .npy; every write is atomic."""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np
import plyfile

from regpipe.cloud import PointCloud
from regpipe.errors import InputError, one_line
from regpipe.files import atomic_write

TEXT_SUFFIXES = {".xyz", ".txt", ".csv", ".pts", ".asc"}
SUFFIXES = {".ply", ".npy", *TEXT_SUFFIXES}


def read_cloud(path: str | os.PathLike) -> PointCloud:
    """Read a cloud; the format comes from the suffix.  Errors name the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unknown cloud format {suffix or '(no suffix)'!r}; known: {', '.join(sorted(SUFFIXES))}")
    try:
        if path.is_dir():
            raise InputError(f"{path}: is a directory, not a file")
        if not path.exists():
            raise InputError(f"{path}: no such file")
        if path.stat().st_size == 0:
            raise InputError(f"{path}: the file is empty")
        if suffix == ".ply":
            return _read_ply(path)
        if suffix == ".npy":
            return _from_columns(np.load(path, allow_pickle=False), path)
        return _read_text(path)
    except InputError:
        raise
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except Exception as exc:  # any parser failure on a bad file is the file's fault
        raise InputError(f"{path}: cannot read ({one_line(exc)})") from None


_PLY_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
    "i1": 1, "u1": 1, "b1": 1, "i2": 2, "u2": 2, "i4": 4, "u4": 4, "f4": 4, "f8": 8,
}
_HEADER_LIMIT = 1 << 16
_END_HEADER = re.compile(rb"[\r\n]end_header(\r\n|\r|\n)")  # the line plyfile stops at, exactly


def _check_ply_size(path: Path) -> None:
    """Refuse a header that promises more data than the file can hold, before anything is allocated.

    Also refuse one with no ``end_header`` line in its first 64 KiB: plyfile reads a
    header byte by byte, so gigabytes of header garbage would take it minutes.
    """
    size = path.stat().st_size
    with open(path, "rb") as stream:
        head = stream.read(_HEADER_LIMIT)
    found = _END_HEADER.search(head)
    if head.startswith(b"ply") and found is None and len(head) == _HEADER_LIMIT:
        raise InputError(f"{path}: PLY header has no end_header line in its first {_HEADER_LIMIT:,} bytes")
    if not head.startswith(b"ply") or found is None:
        return  # not for this check to judge: plyfile reports what is wrong (quickly: the file is short)
    end, body = found.start() + 1, size - found.end()
    binary, needed, record, count = False, 0, 0, 0
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        if words[:1] == ["format"]:
            binary = len(words) > 1 and words[1].startswith("binary")
        elif words[:1] == ["element"] and len(words) == 3 and words[2].isdigit():
            needed += record
            count, record = int(words[2]), 0
        elif words[:1] == ["property"] and len(words) >= 3:
            # a list needs at least its count byte; an ascii value at least a digit and a separator
            width = (1 if words[1] == "list" else _PLY_SIZES.get(words[1], 1)) if binary else 2
            record += count * width
    needed += record
    if needed > body:
        raise InputError(f"{path}: PLY header promises at least {needed} bytes of data, the file holds {body}")


_TRIANGLES = {"face": {"vertex_indices": 3, "vertex_index": 3}}


def _parse_ply(path: Path) -> plyfile.PlyData:
    # Binary triangle meshes: memory-map with the list length known, which reads the Dragon's
    # 871,414 faces at once instead of one by one (seconds); plyfile checks every length.
    try:
        return plyfile.PlyData.read(str(path), mmap="c", known_list_len=_TRIANGLES)
    except plyfile.PlyElementParseError as exc:
        if "unexpected list length" not in str(exc):
            raise
    with open(path, "rb") as stream:
        return plyfile.PlyData.read(stream, mmap=False)


def _read_ply(path: Path) -> PointCloud:
    _check_ply_size(path)
    ply = _parse_ply(path)
    try:
        vertex = ply["vertex"]
    except KeyError:
        raise InputError(f"{path}: PLY file has no 'vertex' element") from None
    names = vertex.data.dtype.names or ()
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise InputError(f"{path}: PLY vertex element lacks propert{'y' if len(missing) == 1 else 'ies'} {', '.join(missing)}")
    points = np.column_stack([vertex[c] for c in "xyz"]).astype(np.float64)
    normals = None
    if all(c in names for c in ("nx", "ny", "nz")):
        normals = np.column_stack([vertex[c] for c in ("nx", "ny", "nz")]).astype(np.float64)
    faces = None
    if "face" in ply:
        face = ply["face"]
        key = next((k for k in ("vertex_indices", "vertex_index") if k in (face.data.dtype.names or ())), None)
        if key is not None and len(face.data):
            lists = face[key]
            if lists.dtype != object:  # read with the known length: already an M x 3 array
                faces = np.asarray(lists)  # PointCloud checks the indices (whole numbers, in range)
            else:
                lengths = np.fromiter((len(f) for f in lists), dtype=np.int64, count=len(lists))
                if (lengths != 3).any():
                    raise InputError(
                        f"{path}: only triangle faces are supported (found faces of {sorted(set(lengths.tolist()))} vertices)")
                faces = np.vstack(lists)
    return _checked(path, points, normals, faces)


#: Longest line of a text cloud, in bytes: a point takes a few dozen; this bounds what reading one line costs.
MAX_LINE = 1 << 16
_CHUNK = 1 << 20


def _read_text(path: Path) -> PointCloud:
    _check_line_lengths(path)
    with open(path, encoding="utf-8-sig", errors="strict") as stream:  # -sig: skip a byte-order mark
        first, second = stream.readline(), stream.readline()
    pts = path.suffix.lower() == ".pts"
    count = None
    if pts and first.strip().isdigit():  # .pts files start with the point count
        count, skip = int(first), 1
        delimiter = "," if "," in second else None
    else:
        delimiter = "," if "," in first else None
        # a header row such as "x,y,z" has no number in it; "1 2 abc" is a bad data line, not a header
        skip = 1 if first.split() and not any(_is_number(v) for v in first.replace(",", " ").split()) else 0
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            data = np.loadtxt(path, delimiter=delimiter, skiprows=skip, ndmin=2, dtype=np.float64,
                              encoding="utf-8-sig")
    except ValueError as exc:
        raise InputError(f"{path}: bad line ({one_line(exc)})") from None
    if not data.size:
        raise InputError(f"{path}: the file holds no points")
    if pts:  # x y z, then intensity and colour, which regpipe does not use
        if count is not None and count != len(data):
            raise InputError(f"{path}: the first line promises {count} points, the file holds {len(data)}")
        if data.shape[1] < 3:
            raise InputError(f"{path}: expected at least 3 columns (x y z), got {data.shape[1]}")
        data = data[:, :3]
    return _from_columns(data, path)


def _check_line_lengths(path: Path) -> None:
    """Refuse a line longer than MAX_LINE before anything reads lines whole (a 3 GB one-line file would be read
    into memory); a chunk at a time, lines ending as in text mode (LF, CRLF or CR)."""
    with open(path, "rb") as stream:
        before, tail = 0, b""  # lines finished before ``tail``: the last one read, perhaps unfinished
        while chunk := stream.read(_CHUNK):
            lines = (tail + chunk).splitlines(keepends=True)
            if max(map(len, lines)) > MAX_LINE:  # rare: only then look line by line, without the line ends
                for number, line in enumerate(lines, before + 1):
                    if len(line.rstrip(b"\r\n")) > MAX_LINE:
                        raise InputError(f"{path}:{number}: line longer than {MAX_LINE:,} bytes (a text cloud "
                                         "holds one point per line)")
            before, tail = before + len(lines) - 1, lines[-1]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _from_columns(data: np.ndarray, path: Path) -> PointCloud:
    if data.ndim != 2 or data.shape[1] not in (3, 6):
        raise InputError(f"{path}: expected 3 columns (x y z) or 6 (x y z nx ny nz), got shape {data.shape}")
    if not np.issubdtype(data.dtype, np.number):
        raise InputError(f"{path}: expected numbers, got dtype {data.dtype}")
    normals = data[:, 3:6] if data.shape[1] == 6 else None
    return _checked(path, data[:, :3], normals, None)


def _checked(path: Path, points, normals, faces) -> PointCloud:
    if not len(points):
        raise InputError(f"{path}: the file holds no points")
    try:
        return PointCloud(points, normals=normals, faces=faces)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def write_ply(path: str | os.PathLike, cloud: PointCloud, *, binary: bool = True) -> None:
    """Write a cloud as PLY with float64 coordinates (normals and faces when present)."""
    path = Path(path)
    fields = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    if cloud.normals is not None:
        fields += [("nx", "f8"), ("ny", "f8"), ("nz", "f8")]
    vertex = np.empty(len(cloud), dtype=fields)
    for j, axis in enumerate("xyz"):
        vertex[axis] = cloud.points[:, j]
        if cloud.normals is not None:
            vertex["n" + axis] = cloud.normals[:, j]
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    if cloud.faces is not None:
        face = np.empty(len(cloud.faces), dtype=[("vertex_indices", "i4", (3,))])
        face["vertex_indices"] = cloud.faces
        elements.append(plyfile.PlyElement.describe(face, "face"))
    ply = plyfile.PlyData(elements, text=not binary, comments=["written by regpipe"])
    with _writing(path) as stream:
        ply.write(stream)


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[IO[bytes]]:
    """A binary stream that replaces ``path`` once complete: a failed write (a full disk) leaves the old file.

    That matters when the output is the input: an in-place write would truncate the only copy first.
    """
    try:
        with atomic_write(path, "wb") as stream:
            yield stream
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None


def write_cloud(path: str | os.PathLike, cloud: PointCloud) -> None:
    """Write a cloud in the format its suffix names: PLY (binary), .npy, or text (.csv with a header).

    Text and .npy hold x y z, then nx ny nz when the cloud has normals (.pts: x y z
    after the point count); only PLY keeps faces.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if path.is_dir():
        raise InputError(f"{path}: cannot write: it is a directory")
    if suffix == ".ply":
        return write_ply(path, cloud)
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unknown cloud format {suffix or '(no suffix)'!r}; known: {', '.join(sorted(SUFFIXES))}")
    columns = cloud.points if cloud.normals is None or suffix == ".pts" else np.hstack([cloud.points, cloud.normals])
    with _writing(path) as stream:
        if suffix == ".npy":
            _write_npy(stream, columns)
        elif suffix == ".csv":
            header = "x,y,z" + (",nx,ny,nz" if columns.shape[1] == 6 else "")
            np.savetxt(stream, columns, fmt="%.17g", delimiter=",", header=header, comments="")
        elif suffix == ".pts":
            np.savetxt(stream, columns, fmt="%.17g", header=str(len(columns)), comments="")
        else:
            np.savetxt(stream, columns, fmt="%.17g")


def _write_npy(stream: IO[bytes], columns: np.ndarray) -> None:
    """What np.save writes, but through ``stream.write``: np.save's ``tofile`` loses the errno of a full disk."""
    array = np.ascontiguousarray(columns)
    np.lib.format.write_array_header_1_0(stream, np.lib.format.header_data_from_array_1_0(array))
    stream.write(array.data)
