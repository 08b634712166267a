"""PointCloud: the value every sampler, index and registrar exchanges."""

from __future__ import annotations

import attrs
import numpy as np

from regpipe.errors import InputError


def _frozen_array(value, dtype, name: str, *, columns: int | None) -> np.ndarray:
    """Validate and return a read-only C-contiguous array (copied unless already so)."""
    try:
        array = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise InputError(f"{name}: cannot be read as an array ({exc})") from None
    if array.dtype.kind not in "biuf":  # complex, dates, durations, strings and objects are not coordinates
        kind = "real numbers" if array.dtype.kind in "cmM" else "numbers"
        raise InputError(f"{name}: expected {kind}, got dtype {array.dtype}")
    if columns is not None and (array.ndim != 2 or array.shape[1] != columns):
        raise InputError(f"{name}: expected an N x {columns} array, got shape {array.shape}")
    if array.dtype != dtype or array.flags.writeable or not array.flags.c_contiguous:
        array = np.array(array, dtype=dtype, order="C", copy=True)
        array.setflags(write=False)
    return array


#: Larger coordinates would overflow the squared distances every index and registrar computes.
MAX_COORDINATE = 1e100


def _finite(name: str, array: np.ndarray, limit: float = np.inf) -> None:
    if not array.size:
        return
    low, high = array.min(), array.max()  # NaN in either if any is NaN: two flat passes, no temporaries
    if np.isfinite(low) and np.isfinite(high) and -limit <= low and high <= limit:
        return
    good = np.isfinite(array) & (np.abs(array) <= limit)
    if not good.all():
        bad = int(np.flatnonzero(~good.all(axis=1))[0])
        if not np.isfinite(array[bad]).all():
            raise InputError(f"{name}: row {bad} is not finite ({array[bad].tolist()})")
        raise InputError(f"{name}: row {bad} has a coordinate beyond +-{limit:g} ({array[bad].tolist()}); "
                         "squared distances would overflow: shift or scale the data")


def _points(value) -> np.ndarray:
    array = _frozen_array(value, np.float64, "points", columns=3)
    _finite("points", array, MAX_COORDINATE)
    return array


def _faces(value) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.dtype.kind in "iu":  # the usual case: no float round trip
        return _frozen_array(value, np.int64, "faces", columns=3)
    array = _frozen_array(value, np.float64, "faces", columns=3)  # floats, bools, lists: checked before the cast
    if not (np.isfinite(array).all() and (array == np.round(array)).all()):
        raise InputError("faces: vertex indices must be whole numbers")
    if array.size and np.abs(array).max() >= 2**62:
        raise InputError("faces: vertex indices out of range")
    return _frozen_array(array, np.int64, "faces", columns=3)


def _normals(value) -> np.ndarray | None:
    if value is None:
        return None
    array = _frozen_array(value, np.float64, "normals", columns=3)
    _finite("normals", array)
    return array


@attrs.frozen(eq=False, repr=False)
class PointCloud:
    """N x 3 float64 points, with optional normals (N x 3) and triangle faces (M x 3).

    Arrays are stored read-only, so a cloud can be shared between pipeline
    stages without defensive copies.
    """

    points: np.ndarray = attrs.field(converter=_points)
    normals: np.ndarray | None = attrs.field(default=None, converter=_normals)
    faces: np.ndarray | None = attrs.field(default=None, converter=_faces)

    def __attrs_post_init__(self) -> None:
        n = len(self.points)
        if self.normals is not None and len(self.normals) != n:
            raise InputError(f"normals: expected {n} rows (one per point), got {len(self.normals)}")
        if self.faces is not None and self.faces.size:
            low, high = int(self.faces.min()), int(self.faces.max())
            if low < 0 or high >= n:
                raise InputError(f"faces: vertex indices must lie in [0, {n}), found {low}..{high}")

    @classmethod
    def of(cls, value, what: str = "cloud") -> PointCloud:
        """``value`` as a PointCloud: a PointCloud as it is, an N x 3 array as its points, an N x 6 array as points
        then normals (x y z nx ny nz); anything else is an InputError naming ``what``."""
        if isinstance(value, cls):
            return value
        if isinstance(value, (np.ndarray, list, tuple)):
            array = np.asarray(value)
            if array.ndim == 2 and array.shape[1] in (3, 6) and array.dtype.kind in "biuf":
                try:
                    return cls(array[:, :3], normals=array[:, 3:] if array.shape[1] == 6 else None)
                except InputError as exc:
                    raise InputError(f"{what}: {exc}") from None
            shape = getattr(array, "shape", None)
            raise InputError(f"{what}: expected a PointCloud, or an N x 3 (x y z) or N x 6 (x y z nx ny nz) array of "
                             f"numbers, got an array of shape {shape} and dtype {array.dtype}")
        raise InputError(f"{what}: expected a PointCloud, or an N x 3 or N x 6 array, got {type(value).__name__}")

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        extras = [w for w, a in (("normals", self.normals), ("faces", self.faces)) if a is not None]
        return f"PointCloud({len(self)} points{''.join(', ' + e for e in extras)})"

    @property
    def diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal (0 for an empty cloud)."""
        if not len(self):
            return 0.0
        columns = self.points.T  # a column at a time: numpy's max(axis=0) on N x 3 is ~20x slower
        return float(np.sqrt(sum((c.max() - c.min()) ** 2 for c in columns)))

    def select(self, indices: np.ndarray) -> PointCloud:
        """The cloud of the given points (faces are dropped: they no longer index it)."""
        indices = np.asarray(indices)
        if indices.dtype.kind not in "biu" or indices.ndim != 1:
            raise InputError(f"select: expected a 1-D array of integer indices or a boolean mask, got "
                             f"dtype {indices.dtype} and shape {indices.shape}")
        if indices.dtype.kind == "b" and len(indices) != len(self):
            raise InputError(f"select: a boolean mask needs {len(self)} entries, got {len(indices)}")
        if indices.dtype.kind != "b" and indices.size and not (-len(self) <= indices.min() and indices.max() < len(self)):
            raise InputError(f"select: indices must lie in [0, {len(self)}), found {indices.min()}..{indices.max()}")
        normals = None if self.normals is None else self.normals[indices]
        return PointCloud(self.points[indices], normals=normals)

    def transformed(self, transform) -> PointCloud:
        """The cloud moved by a RigidTransform or a 4 x 4 rigid matrix (normals rotated, faces kept)."""
        from regpipe.transform import RigidTransform

        if not isinstance(transform, RigidTransform):
            transform = RigidTransform(transform)
        normals = None if self.normals is None else self.normals @ transform.rotation.T
        return PointCloud(transform.apply(self.points), normals=normals, faces=self.faces)

    def require(self, minimum: int, what: str) -> None:
        """Raise InputError unless the cloud has at least ``minimum`` points."""
        if len(self) < minimum:
            raise InputError(f"{what} needs at least {minimum} points, the cloud has {len(self)}")
