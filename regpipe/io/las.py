"""LAS and LAZ (laspy, lazrs for LAZ; both imported only when such a file is read or written, LAZ decoded in a
child process).

LAS stores each coordinate as a 32-bit integer X, read as X * scale + offset (scale and offset per axis, doubles in
the header): coordinates on a decimal grid can be stored exactly, others are quantised.
"""

from __future__ import annotations

import importlib.util
import io
import os
from pathlib import Path

import numpy as np

from regpipe.cloud import PointCloud
from regpipe.errors import InputError
from regpipe.io.common import NORMAL_FIELDS, checked, writing
from regpipe.io.las_decoder import decode, decode_in_child
from regpipe.io.las_header import check_header

_INT32 = 2**31 - 1
_SCALES = [float(f"1e-{k}") for k in range(10)]  # 1, 0.1, ... 1e-9: the exact grids tried, coarse first
_DEFAULT_SCALE = 1e-6  # finest quantum used for coordinates on no grid (a micrometre, for metres)


def _installed(path: Path, compressed: bool) -> None:
    """laspy (and, for LAZ, its lazrs backend) must be installed; found without importing them."""
    if importlib.util.find_spec("laspy") is None:
        raise InputError(f"{path}: LAS and LAZ files need laspy: pip install laspy lazrs")
    if compressed and importlib.util.find_spec("lazrs") is None:
        raise InputError(f"{path}: LAZ files need the lazrs backend: pip install lazrs")


def _laspy(path: Path, compressed: bool):
    """laspy, imported only when a LAS or LAZ file is written or read in this process."""
    _installed(path, compressed)
    import laspy

    return laspy


def read_las(path: Path) -> PointCloud:
    """x y z (and normals from extra dimensions normal_x normal_y normal_z) of a LAS or LAZ file.

    The header is checked against the file's size first (las_header); LAZ is decoded in a child process under a
    memory limit (las_decoder), as its native decoder can abort the process on a corrupt file.
    """
    _installed(path, path.suffix.lower() == ".laz")
    with open(path, "rb") as stream:
        if stream.read(4) != b"LASF":
            raise InputError(f"{path}: not a LAS file (it does not start with 'LASF')")
        layout = check_header(path, stream, os.fstat(stream.fileno()).st_size)
    if layout.compressed:
        _installed(path, True)  # a LAZ file named .las: lazrs is needed all the same
        table = decode_in_child(path, layout.decoded_bytes)
    else:
        table = decode(path)
    return checked(path, table[:, :3], table[:, 3:6] if table.shape[1] == 6 else None, None)


def _axis(path: Path, values: np.ndarray, scale: float | None) -> tuple[float, float, np.ndarray]:
    """Scale, offset and integers for one axis: exact on the coarsest grid that holds it, else quantised."""
    low, high = (float(values.min()), float(values.max())) if len(values) else (0.0, 0.0)
    if scale is None:
        for step in _SCALES:
            # offset 0 first: X * scale + 0 is the grid value itself; a centred offset adds a rounding
            for offset in (0.0, float(np.rint((low + high) / 2 / step)) * step):
                with np.errstate(all="ignore"):
                    stored = np.rint((values - offset) / step)
                if len(values) and np.abs(stored).max() > _INT32:
                    continue
                if np.array_equal(stored * step + offset, values):
                    return step, offset, stored.astype(np.int32)
        # on no grid: a micrometre, or as fine as int32 allows over the extent
        scale = next((s for s in _SCALES[::-1] if s >= _DEFAULT_SCALE and (high - low) / s < _INT32), None)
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
    axes = [_axis(path, cloud.points[:, j], scale) for j in range(3)]
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([a[0] for a in axes])
    header.offsets = np.array([a[1] for a in axes])
    las = laspy.LasData(header)
    las.X, las.Y, las.Z = (a[2] for a in axes)  # the integers checked above, not laspy's own rounding
    if cloud.normals is not None:
        las.add_extra_dims([laspy.ExtraBytesParams(name=n, type=np.float64) for n in NORMAL_FIELDS])
        for j, name in enumerate(NORMAL_FIELDS):
            las[name] = cloud.normals[:, j]
    if not compressed:
        with writing(path) as stream:
            las.write(stream)
        return
    # lazrs compresses into memory first: writing through it, a full disk came back as "LazrsError: Failed to
    # call write", the OSError lost; the bytes are then written as any other file's
    buffer = io.BytesIO()
    las.write(buffer, do_compress=True, laz_backend=laspy.LazBackend.Lazrs)
    with writing(path) as stream:
        stream.write(buffer.getbuffer())
