"""PCD, PCL's format (ascii, binary, binary_compressed), read and written here with every size checked first.

PCL's format (pointclouds.org/documentation/tutorials/pcd_file_format.html) is read and written here rather than by
pypcd4 1.5.1, which loses digits writing ascii (%.10f), writes binary when asked for binary_compressed data that does
not shrink, reads a truncated binary file as fewer points, allocates what a binary_compressed header promises before
checking it, reads a header line without a length bound, and splits a COUNT > 1 field into planes of its own in
binary_compressed data, where PCL keeps it whole.
"""

from __future__ import annotations

import os
import struct
import warnings
from pathlib import Path

import numpy as np

from regpipe.cloud import PointCloud
from regpipe.errors import InputError, one_line
from regpipe.memory import check_fits
from regpipe.io.common import HEADER_LIMIT, NORMAL_FIELDS, check_line_lengths, checked, columns_of, writing

_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
          ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_KEYS = {"VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA"}
PCD_DATA = ("ascii", "binary", "binary_compressed")
_LZF_RATIO = 90  # LZF expands at most 88-fold (264 bytes from a 3-byte back reference): a larger claim is a lie


def _header(path: Path) -> tuple[dict[str, list[str]], int]:
    """The header's keywords and their words, and where the data starts; read from the first 64 KiB only."""
    with open(path, "rb") as stream:
        head = stream.read(HEADER_LIMIT)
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
        if key.upper() not in _KEYS:
            raise InputError(f"{path}: not a PCD file (header line {number} starts with {key[:40]!r})")
        header[key.upper()] = words
        if key.upper() == "DATA":
            return header, start
    if len(head) == HEADER_LIMIT:
        raise InputError(f"{path}: PCD header has no DATA line in its first {HEADER_LIMIT:,} bytes")
    raise InputError(f"{path}: PCD header has no DATA line")


def _number(path: Path, header: dict, key: str, default: int | None = None) -> int:
    words = header.get(key)
    if words is None and default is not None:
        return default
    if not words or len(words) != 1 or not words[0].isdigit():
        raise InputError(f"{path}: PCD header needs one whole number for {key}, got {' '.join(words or []) or 'none'}")
    return int(words[0])


def read_pcd(path: Path) -> PointCloud:
    """x y z (and normal_x normal_y normal_z when all are there; field names in either case) of a PCD file; an
    organised cloud's holes dropped."""
    header, start = _header(path)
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
        if (kind.upper(), int(size)) not in _TYPES:
            raise InputError(f"{path}: PCD field {name!r} has TYPE {kind} SIZE {size}, which PCD does not define")
        kinds.append(_TYPES[kind.upper(), int(size)])
    width, height = _number(path, header, "WIDTH"), _number(path, header, "HEIGHT", 1)
    points = _number(path, header, "POINTS", width * height)
    if points != width * height:
        raise InputError(f"{path}: PCD header says POINTS {points} but WIDTH x HEIGHT is {width} x {height}")
    data = header["DATA"][0].lower() if header["DATA"] else ""
    if data not in PCD_DATA:
        raise InputError(f"{path}: unknown PCD DATA kind {data!r}; known: {', '.join(PCD_DATA)}")
    counts = [int(c) for c in counts]
    index = {}  # the first field of each name, in either case ("X Y Z"): "_" names padding, which may repeat
    for i, name in enumerate(fields):
        index.setdefault(name.lower(), i)
    missing = [c for c in "xyz" if c not in index]
    if missing:
        raise InputError(f"{path}: PCD file lacks field{'' if len(missing) == 1 else 's'} {', '.join(missing)} "
                         f"(its fields: {' '.join(fields)[:120]})")
    wanted = [index[c] for c in "xyz"]
    if all(n in index for n in NORMAL_FIELDS):
        wanted += [index[n] for n in NORMAL_FIELDS]
    if any(counts[i] != 1 for i in wanted):
        raise InputError(f"{path}: PCD fields x, y, z (and normals) must have COUNT 1")
    if not points:
        raise InputError(f"{path}: the file holds no points")
    body = path.stat().st_size - start
    reader = {"ascii": _ascii, "binary": _binary, "binary_compressed": _compressed}[data]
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
    return checked(path, coordinates, normals, None)


def _ascii(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
    values = sum(counts)
    if points * values * 2 - 1 > body:  # a value takes at least a digit and a separator
        raise InputError(f"{path}: PCD header promises {points} points of {values} values, the file holds "
                         f"{body} bytes of data")
    check_line_lengths(path)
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


def _record(kinds, counts) -> np.dtype:
    return np.dtype([(f"f{i}", kind, (count,)) if count > 1 else (f"f{i}", kind)
                     for i, (kind, count) in enumerate(zip(kinds, counts))])


def _binary(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
    record = _record(kinds, counts)
    if points * record.itemsize > body:
        raise InputError(f"{path}: PCD header promises {points} points ({points * record.itemsize} bytes), the "
                         f"file holds {body} bytes of data")
    table = np.fromfile(path, dtype=record, count=points, offset=start)
    return np.column_stack([table[f"f{i}"] for i in wanted]).astype(np.float64)


def _compressed(path, start, body, points, kinds, counts, wanted) -> np.ndarray:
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
        # the unpacked bytes, then the wanted fields as float64 (stacked, then converted): sized before any of it
        check_fits(unpacked + 2 * points * len(wanted) * 8, f"{path}: decoding its binary_compressed data")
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
    names = ["x", "y", "z"] + (list(NORMAL_FIELDS) if cloud.normals is not None else [])
    columns = columns_of(cloud)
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
    with writing(path) as stream:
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
