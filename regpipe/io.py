"""Reading and writing clouds: PLY (plyfile), PCD, LAS/LAZ (laspy), XYZ/CSV text, .npy; every write is atomic."""

from __future__ import annotations

import contextlib
import os
import re
import struct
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
LAS_SUFFIXES = {".las", ".laz"}
SUFFIXES = {".ply", ".pcd", ".npy", *LAS_SUFFIXES, *TEXT_SUFFIXES}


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
        if suffix == ".pcd":
            return _read_pcd(path)
        if suffix in LAS_SUFFIXES:
            return _read_las(path)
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
    """Write a cloud in the format its suffix names: PLY and PCD (binary), LAS/LAZ, .npy, or text (.csv with a header).

    Text and .npy hold x y z, then nx ny nz when the cloud has normals (.pts: x y z
    after the point count); only PLY keeps faces.  LAS quantises coordinates (see write_las).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if path.is_dir():
        raise InputError(f"{path}: cannot write: it is a directory")
    if suffix == ".ply":
        return write_ply(path, cloud)
    if suffix == ".pcd":
        return write_pcd(path, cloud)
    if suffix in LAS_SUFFIXES:
        return write_las(path, cloud)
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


# --------------------------------------------------------------------------- PCD
# PCL's format (pointclouds.org/documentation/tutorials/pcd_file_format.html), read and written here
# rather than by pypcd4 1.5.1, which loses digits writing ascii (%.10f), writes binary when asked for
# binary_compressed data that does not shrink, reads a truncated binary file as fewer points, allocates
# what a binary_compressed header promises before checking it, reads a header line without a length bound,
# and splits a COUNT > 1 field into planes of its own in binary_compressed data, where PCL keeps it whole.

_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
              ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_PCD_KEYS = {"VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"}
PCD_DATA = ("ascii", "binary", "binary_compressed")
_PCD_NORMALS = ("normal_x", "normal_y", "normal_z")
_LZF_RATIO = 90  # LZF expands at most 88-fold (264 bytes from a 3-byte back reference): a larger claim is a lie


def _pcd_header(path: Path) -> tuple[dict[str, list[str]], int]:
    """The header's keywords and their words, and where the data starts; read from the first 64 KiB only."""
    with open(path, "rb") as stream:
        head = stream.read(_HEADER_LIMIT)
    header: dict[str, list[str]] = {}
    start = 0
    for number, raw in enumerate(head.split(b"\n")[:-1], 1):  # the last piece has no line end: not a whole line
        start += len(raw) + 1
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise InputError(f"{path}: not a PCD file (header line {number} is not text)") from None
        if not line or line.startswith("#"):
            continue
        key, *words = line.split()
        if key.upper() not in _PCD_KEYS:
            raise InputError(f"{path}: not a PCD file (header line {number} starts with {key[:40]!r})")
        header[key.upper()] = words
        if key.upper() == "DATA":
            return header, start
    if len(head) == _HEADER_LIMIT:
        raise InputError(f"{path}: PCD header has no DATA line in its first {_HEADER_LIMIT:,} bytes")
    raise InputError(f"{path}: PCD header has no DATA line")


def _pcd_number(path: Path, header: dict, key: str, default: int | None = None) -> int:
    words = header.get(key)
    if words is None and default is not None:
        return default
    if not words or len(words) != 1 or not words[0].isdigit():
        raise InputError(f"{path}: PCD header needs one whole number for {key}, got {' '.join(words or []) or 'none'}")
    return int(words[0])


def _read_pcd(path: Path) -> PointCloud:
    header, start = _pcd_header(path)
    fields = header.get("FIELDS", [])
    sizes, types = header.get("SIZE", []), header.get("TYPE", [])
    counts = header.get("COUNT", ["1"] * len(fields))  # COUNT is optional: one value per field
    if not fields or not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(f"{path}: PCD header needs FIELDS, SIZE, TYPE (and COUNT) of one length, got "
                         f"{len(fields)}, {len(sizes)}, {len(types)}, {len(counts)}")
    if not all(w.isdigit() for w in sizes + counts) or "0" in counts:
        raise InputError(f"{path}: PCD SIZE and COUNT must be positive whole numbers")
    kinds = []
    for name, size, kind in zip(fields, sizes, types):
        if (kind.upper(), int(size)) not in _PCD_TYPES:
            raise InputError(f"{path}: PCD field {name!r} has TYPE {kind} SIZE {size}, which PCD does not define")
        kinds.append(_PCD_TYPES[kind.upper(), int(size)])
    width, height = _pcd_number(path, header, "WIDTH"), _pcd_number(path, header, "HEIGHT", 1)
    points = _pcd_number(path, header, "POINTS", width * height)
    if points != width * height:
        raise InputError(f"{path}: PCD header says POINTS {points} but WIDTH x HEIGHT is {width} x {height}")
    data = header["DATA"][0].lower() if header["DATA"] else ""
    if data not in PCD_DATA:
        raise InputError(f"{path}: unknown PCD DATA kind {data!r}; known: {', '.join(PCD_DATA)}")
    counts = [int(c) for c in counts]
    index = {}  # the first field of each name: "_" names padding, which may repeat
    for i, name in enumerate(fields):
        index.setdefault(name, i)
    missing = [c for c in "xyz" if c not in index]
    if missing:
        raise InputError(f"{path}: PCD file lacks field{'' if len(missing) == 1 else 's'} {', '.join(missing)}")
    wanted = [index[c] for c in "xyz"]
    if all(n in index for n in _PCD_NORMALS):
        wanted += [index[n] for n in _PCD_NORMALS]
    if any(counts[i] != 1 for i in wanted):
        raise InputError(f"{path}: PCD fields x, y, z (and normals) must have COUNT 1")
    if not points:
        raise InputError(f"{path}: the file holds no points")
    body = path.stat().st_size - start
    reader = {"ascii": _pcd_ascii, "binary": _pcd_binary, "binary_compressed": _pcd_compressed}[data]
    columns = reader(path, start, body, points, kinds, counts, wanted)
    coordinates, normals = columns[:, :3], (columns[:, 3:] if len(wanted) == 6 else None)
    if height > 1:  # organised: a hole is a point with non-finite coordinates, which PCL writes as NaN
        keep = np.isfinite(coordinates).all(axis=1)
        if not keep.any():
            raise InputError(f"{path}: the organised cloud holds no finite points")
        coordinates, normals = coordinates[keep], (None if normals is None else normals[keep])
    if normals is not None and not np.isfinite(normals).all():
        # PCL's normal estimation leaves NaN where a neighbourhood was too small: the points are good, the
        # normals are not all there, and a cloud's normals are all or none
        normals = None
    return _checked(path, coordinates, normals, None)


def _pcd_ascii(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
    values = sum(counts)
    if points * values * 2 - 1 > body:  # a value takes at least a digit and a separator
        raise InputError(f"{path}: PCD header promises {points} points of {values} values, the file holds "
                         f"{body} bytes of data")
    _check_line_lengths(path)
    with open(path, encoding="ascii") as stream:
        stream.seek(start)
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
                table = np.loadtxt(stream, dtype=np.float64, ndmin=2, comments=None, max_rows=points + 1)  # 1 too many
        except ValueError as exc:
            raise InputError(f"{path}: bad PCD data line ({one_line(exc)})") from None
    if len(table) != points or (len(table) and table.shape[1] != values):
        raise InputError(f"{path}: PCD header promises {points} points of {values} values, the data holds "
                         f"{len(table)} rows of {table.shape[1] if len(table) else 0}")
    first = np.cumsum([0] + counts)  # a field's first column: a COUNT > 1 field takes COUNT columns
    # every digit the text holds is kept, whatever SIZE says: Open3D writes doubles' digits under SIZE 4
    return table[:, first[wanted]]


def _pcd_record(kinds, counts) -> np.dtype:
    return np.dtype([(f"f{i}", kind, (count,)) if count > 1 else (f"f{i}", kind)
                     for i, (kind, count) in enumerate(zip(kinds, counts))])


def _pcd_binary(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
    record = _pcd_record(kinds, counts)
    if points * record.itemsize > body:
        raise InputError(f"{path}: PCD header promises {points} points ({points * record.itemsize} bytes), the "
                         f"file holds {body} bytes of data")
    table = np.fromfile(path, dtype=record, count=points, offset=start)
    return np.column_stack([table[f"f{i}"] for i in wanted]).astype(np.float64)


def _pcd_compressed(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
    # two sizes, then the LZF-compressed fields one after the other ("XXYYZZ"), a COUNT > 1 field whole per point
    widths = [np.dtype(kind).itemsize * count for kind, count in zip(kinds, counts)]
    expected = points * sum(widths)
    with open(path, "rb") as stream:
        stream.seek(start)
        sizes = stream.read(8)
        if len(sizes) < 8:
            raise InputError(f"{path}: PCD binary_compressed data is truncated (no sizes)")
        packed, unpacked = struct.unpack("<II", sizes)
        if unpacked != expected:
            raise InputError(f"{path}: PCD binary_compressed data unpacks to {unpacked} bytes, the header's "
                             f"{points} points take {expected}")
        if packed > body - 8:
            raise InputError(f"{path}: PCD binary_compressed data is truncated ({packed} bytes promised, "
                             f"{body - 8} held)")
        if unpacked > _LZF_RATIO * packed + 64:
            raise InputError(f"{path}: PCD binary_compressed sizes are impossible ({packed} bytes cannot unpack "
                             f"to {unpacked})")
        compressed = stream.read(packed)
    lzf = _lzf()
    try:
        raw = lzf.decompress(compressed, unpacked)
    except ValueError:
        raw = None
    if raw is None or len(raw) != unpacked:
        raise InputError(f"{path}: PCD binary_compressed data is corrupt (it does not unpack to {unpacked} bytes)")
    offsets = np.cumsum([0] + widths) * points
    return np.column_stack([np.frombuffer(raw, dtype=kinds[i], count=points, offset=int(offsets[i]))
                            for i in wanted]).astype(np.float64)


def _lzf():
    """The LZF codec (python-neo-lzf), imported only for binary_compressed PCD."""
    try:
        import lzf
    except ImportError:
        raise InputError("binary_compressed PCD needs the LZF codec: pip install python-neo-lzf") from None
    return lzf


def write_pcd(path: str | os.PathLike, cloud: PointCloud, *, data: str = "binary", single: bool = False) -> None:
    """Write a cloud as PCD: x y z (and normal_x normal_y normal_z) as doubles (F 8), so it reads back bit-exact.

    ``data`` is ``"binary"``, ``"ascii"`` (17 significant digits: exact too) or ``"binary_compressed"`` (LZF).
    ``single``: floats (F 4) instead, rounded to float32, for readers that take no doubles (Open3D's legacy
    ``o3d.io.read_point_cloud`` reads binary F 8 fields as garbage; its ``o3d.t.io`` and PCL read them right).
    """
    path = Path(path)
    if data not in PCD_DATA:
        raise InputError(f"{path}: unknown PCD DATA kind {data!r}; known: {', '.join(PCD_DATA)}")
    names = ["x", "y", "z"] + (list(_PCD_NORMALS) if cloud.normals is not None else [])
    columns = cloud.points if cloud.normals is None else np.hstack([cloud.points, cloud.normals])
    size, dtype = (4, "<f4") if single else (8, "<f8")
    if single:
        with np.errstate(over="ignore"):
            columns = columns.astype(np.float32)
        if not np.isfinite(columns).all():
            raise InputError(f"{path}: coordinates beyond float32's range (3.4e38) cannot be written as single")
    n, k = len(cloud), len(names)
    header = (f"# .PCD v0.7 - Point Cloud Data file format, written by regpipe\nVERSION 0.7\n"
              f"FIELDS {' '.join(names)}\nSIZE {' '.join([str(size)] * k)}\nTYPE {' '.join(['F'] * k)}\n"
              f"COUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    with _writing(path) as stream:
        stream.write(header.encode("ascii"))
        if data == "ascii":
            # every digit of the (float32-rounded) value: a float32 reader and a double one read the same number
            np.savetxt(stream, columns.astype(np.float64), fmt="%.17g")
        elif data == "binary":
            stream.write(np.ascontiguousarray(columns, dtype=dtype).data)
        else:
            raw = np.ascontiguousarray(columns.T, dtype=dtype).tobytes()  # field after field, as PCL packs it
            # room for data that does not shrink: LZF then stores it as literal runs, 1 byte per 32 more
            packed = _lzf().compress(raw, len(raw) + len(raw) // 32 + 64) if raw else b""
            stream.write(struct.pack("<II", len(packed), len(raw)))
            stream.write(packed)


# --------------------------------------------------------------------------- LAS / LAZ
# LAS stores each coordinate as a 32-bit integer X, read as X * scale + offset (scale and offset per axis,
# doubles in the header): coordinates on a decimal grid can be stored exactly, others are quantised.

_INT32 = 2**31 - 1
_LAS_SCALES = [float(f"1e-{k}") for k in range(10)]  # 1, 0.1, ... 1e-9: the exact grids tried, coarse first
_LAS_DEFAULT_SCALE = 1e-6  # finest quantum used for coordinates on no grid (a micrometre, for metres)
_LAZ_RATIO = 4096  # a LAZ point takes far more than 1/4096 of its record: a larger claim is a lie


def _laspy(path: Path, compressed: bool):
    """laspy (and, for LAZ, its lazrs backend), imported only when a LAS or LAZ file is read or written."""
    try:
        import laspy
    except ImportError:
        raise InputError(f"{path}: LAS and LAZ files need laspy: pip install laspy lazrs") from None
    if compressed and not laspy.LazBackend.Lazrs.is_available():
        raise InputError(f"{path}: LAZ files need the lazrs backend: pip install lazrs")
    return laspy


def _read_las(path: Path) -> PointCloud:
    laspy = _laspy(path, path.suffix.lower() == ".laz")
    with open(path, "rb") as stream:
        if stream.read(4) != b"LASF":
            raise InputError(f"{path}: not a LAS file (it does not start with 'LASF')")
    with laspy.open(path) as reader:
        header = reader.header
        if header.are_points_compressed:
            _laspy(path, True)  # a LAZ file named .las: lazrs is needed all the same
        count, record = header.point_count, header.point_format.size
        body = path.stat().st_size - header.offset_to_point_data
        ratio = _LAZ_RATIO if header.are_points_compressed else 1
        if count * record > ratio * max(body, 0):
            raise InputError(f"{path}: LAS header promises {count} points ({count * record} bytes), the file holds "
                             f"{max(body, 0)} bytes of point data")
        las = reader.read()
    if len(las.points) != count:
        raise InputError(f"{path}: LAS header promises {count} points, the file holds {len(las.points)}")
    points = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    extra = set(las.point_format.extra_dimension_names)
    normals = None
    if all(n in extra for n in _PCD_NORMALS):
        normals = np.column_stack([np.asarray(las[n], dtype=np.float64) for n in _PCD_NORMALS])
    return _checked(path, points, normals, None)


def _las_axis(path: Path, values: np.ndarray, scale: float | None) -> tuple[float, float, np.ndarray]:
    """Scale, offset and integers for one axis: exact on the coarsest grid that holds it, else quantised."""
    low, high = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
    if scale is None:
        for step in _LAS_SCALES:
            # offset 0 first: X * scale + 0 is the grid value itself; a centred offset adds a rounding
            for offset in (0.0, float(np.rint((low + high) / 2 / step)) * step):
                with np.errstate(all="ignore"):
                    stored = np.rint((values - offset) / step)
                if len(values) and np.abs(stored).max() > _INT32:
                    continue
                if np.array_equal(stored * step + offset, values):
                    return step, offset, stored.astype(np.int32)
        # on no grid: a micrometre, or as fine as int32 allows over the extent
        scale = next((s for s in _LAS_SCALES[::-1] if s >= _LAS_DEFAULT_SCALE and (high - low) / s < _INT32), None)
        if scale is None:
            raise InputError(f"{path}: LAS stores 32-bit integers times a scale; an extent of {high - low:g} does "
                             "not fit even at scale 1: shift or scale the data")
    offset = float(np.rint((low + high) / 2 / scale)) * scale
    stored = np.rint((values - offset) / scale)
    if len(values) and np.abs(stored).max() > _INT32:
        raise InputError(f"{path}: LAS stores 32-bit integers times a scale; an extent of {high - low:g} does not "
                         f"fit at scale {scale:g}")
    return scale, offset, stored.astype(np.int32)


def write_las(path: str | os.PathLike, cloud: PointCloud, *, scale: float | None = None) -> None:
    """Write a cloud as LAS 1.4 (point format 6), or LAZ (compressed by lazrs) when the suffix is .laz.

    LAS holds each coordinate as a 32-bit integer times a scale, plus an offset.  By default each axis
    gets the coarsest decimal scale (1 down to 1e-9) at which its coordinates read back bit-exact (so
    coordinates that are k * 0.001 round-trip exactly, but not k / 1000 nor np.round(x, 3), which may differ
    from k * 0.001 in the last bit, as LAS readers compute X * scale + offset); others are quantised to
    1e-6 of the unit, or to the finest decimal scale at which the extent fits int32.  A given ``scale``
    is used for every axis (quantising to it).  An extent that does not fit is an InputError.
    Normals, when present, are stored as float64 extra dimensions normal_x, normal_y, normal_z.
    """
    path = Path(path)
    compressed = path.suffix.lower() == ".laz"
    laspy = _laspy(path, compressed)
    axes = [_las_axis(path, cloud.points[:, j], scale) for j in range(3)]
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([a[0] for a in axes])
    header.offsets = np.array([a[1] for a in axes])
    las = laspy.LasData(header)
    las.X, las.Y, las.Z = (a[2] for a in axes)  # the integers checked above, not laspy's own rounding
    if cloud.normals is not None:
        las.add_extra_dims([laspy.ExtraBytesParams(name=n, type=np.float64) for n in _PCD_NORMALS])
        for j, name in enumerate(_PCD_NORMALS):
            las[name] = cloud.normals[:, j]
    with _writing(path) as stream:
        las.write(stream, do_compress=compressed,
                  laz_backend=laspy.LazBackend.Lazrs if compressed else None)
