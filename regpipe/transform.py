"""RigidTransform: a validated 4 x 4 rotation-plus-translation matrix.

Conversions to and from rotation vectors and quaternions go through
scipy.spatial.transform.Rotation.  Quaternions are (x, y, z, w), scalar last,
as scipy and bun.conf write them.
"""

from __future__ import annotations

import io
import math
import warnings
from pathlib import Path

import attrs
import numpy as np

from regpipe.errors import InputError, one_line


def _rotation():
    """scipy's Rotation, imported when first needed: scipy.spatial takes a third of a second to import."""
    from scipy.spatial.transform import Rotation

    return Rotation

#: Largest deviation from orthonormality accepted in a rotation block.
ORTHONORMAL_TOL = 1e-6


def _real_array(value, what: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape``, or an InputError naming ``what``."""
    try:
        array = np.asarray(value)
        if array.dtype.kind not in "biuf":  # complex, strings, dates: not a transform
            raise ValueError(f"dtype {array.dtype}")
        array = np.array(array, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected real numbers ({exc})") from None
    if array.shape != shape:
        raise InputError(f"{what}: expected shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise InputError(f"{what}: has non-finite entries ({array.tolist()})")
    return array


def _rigid_matrix(value) -> np.ndarray:
    # Every registrar iteration makes one of these: the checks are written to cost microseconds.
    try:
        matrix = np.asarray(value)
        if matrix.dtype.kind not in "biuf":
            raise ValueError(f"dtype {matrix.dtype} is not real numbers")
        matrix = np.array(matrix, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"transform: cannot be read as a 4 x 4 matrix ({exc})") from None
    if matrix.shape != (4, 4):
        raise InputError(f"transform: expected a 4 x 4 matrix, got shape {matrix.shape}")
    rows = matrix.tolist()  # checks on Python floats: numpy's per-call overhead dwarfs 16 numbers
    if not all(map(math.isfinite, rows[0] + rows[1] + rows[2] + rows[3])):
        raise InputError("transform: matrix has non-finite entries")
    if max(abs(rows[3][0]), abs(rows[3][1]), abs(rows[3][2]), abs(rows[3][3] - 1.0)) > 1e-9:
        raise InputError(f"transform: last row must be 0 0 0 1, got {rows[3]}")
    (a, b, c, _), (d, e, f, _), (g, h, i, _) = rows[:3]
    deviation = max(  # max |R^T R - I|: the columns' lengths and dot products
        abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0), abs(c * c + f * f + i * i - 1.0),
        abs(a * b + d * e + g * h), abs(a * c + d * f + g * i), abs(b * c + e * f + h * i),
    )
    if deviation > ORTHONORMAL_TOL:
        raise InputError(
            f"transform: rotation block is not orthonormal (max |R^T R - I| = {deviation:.3g}; "
            "scale and shear are not rigid)"
        )
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0:
        raise InputError("transform: rotation block has determinant -1 (a reflection, not a rotation)")
    matrix[3] = _LAST_ROW
    matrix.setflags(write=False)
    return matrix


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


@attrs.frozen(eq=False, repr=False)
class RigidTransform:
    """A proper rigid motion x -> R x + t, stored as a read-only 4 x 4 matrix."""

    matrix: np.ndarray = attrs.field(converter=_rigid_matrix)

    # construction -----------------------------------------------------------
    @classmethod
    def identity(cls) -> RigidTransform:
        return cls(np.eye(4))

    @classmethod
    def _checked(cls, matrix: np.ndarray) -> RigidTransform:
        """A transform of a float64 4 x 4 already known to be rigid, without the checks (the ICP loop's history: its
        poses are composed of steps it has checked itself, regpipe.kit._steps.advance); the matrix becomes read-only."""
        matrix.setflags(write=False)
        transform = object.__new__(cls)
        object.__setattr__(transform, "matrix", matrix)
        return transform

    @classmethod
    def of(cls, value, what: str = "transform") -> RigidTransform:
        """``value`` as a RigidTransform: one as it is, a 4 x 4 rigid matrix (array or nested lists) made one;
        anything else is an InputError naming ``what``."""
        if isinstance(value, cls):
            return value
        if isinstance(value, (np.ndarray, list, tuple)):
            try:
                return cls(value)
            except InputError as exc:
                raise InputError(f"{what}: {exc}") from None
        raise InputError(f"{what}: expected a RigidTransform or a 4 x 4 matrix, got {type(value).__name__}")

    @classmethod
    def from_rotation_translation(cls, rotation, translation=(0.0, 0.0, 0.0)) -> RigidTransform:
        matrix = np.eye(4)
        matrix[:3, :3] = _real_array(rotation, "rotation", (3, 3))
        matrix[:3, 3] = _real_array(translation, "translation", (3,))
        return cls(matrix)

    @classmethod
    def from_rotvec(cls, rotvec, translation=(0.0, 0.0, 0.0), *, degrees: bool = False) -> RigidTransform:
        rotation = _rotation().from_rotvec(_real_array(rotvec, "rotation vector", (3,)), degrees=degrees)
        return cls.from_rotation_translation(rotation.as_matrix(), translation)

    @classmethod
    def from_quaternion(cls, quaternion_xyzw, translation=(0.0, 0.0, 0.0)) -> RigidTransform:
        quaternion = _real_array(quaternion_xyzw, "quaternion", (4,))
        if not np.linalg.norm(quaternion) > 0:
            raise InputError("quaternion: expected 4 finite numbers, not all zero, got [0, 0, 0, 0]")
        return cls.from_rotation_translation(_rotation().from_quat(quaternion).as_matrix(), translation)

    @classmethod
    def load(cls, path: str | Path) -> RigidTransform:
        """Read a 4 x 4 matrix from a text file, as numpy.savetxt writes it."""
        path = Path(path)
        matrix = _matrix_in(path)
        try:
            return cls(matrix)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None

    @classmethod
    def from_published(cls, matrix, tolerance: float | None = None) -> tuple[RigidTransform, float]:
        """A published 4 x 4 matrix as a RigidTransform, and its rotation block's deviation from orthonormality.

        A block orthonormal within :data:`ORTHONORMAL_TOL` is kept as it is (the constructor's own check); one within
        ``tolerance`` is replaced by the nearest rotation (SVD: ``U V^T``, determinant +1); one beyond it, or a
        reflection, is an InputError as the constructor's.  The deviation is the caller's to report (see
        :func:`projection_note`).  The constructor itself stays strict: it guards what registrars return.
        """
        tolerance = PUBLISHED_TOL if tolerance is None else tolerance
        array = _real_array(matrix, "transform", (4, 4))
        rotation = array[:3, :3]
        deviation = orthonormality_deviation(rotation)
        if deviation > ORTHONORMAL_TOL:
            if not deviation <= tolerance:
                raise InputError(
                    f"transform: rotation block is not orthonormal (max |R^T R - I| = {deviation:.3g}, beyond the "
                    f"{tolerance:g} accepted in a published matrix; scale and shear are not rigid)"
                )
            if np.linalg.det(rotation) < 0:
                raise InputError("transform: rotation block has determinant -1 (a reflection, not a rotation)")
            u, _, vt = np.linalg.svd(rotation)
            array = array.copy()
            array[:3, :3] = u @ vt  # the nearest orthogonal matrix; det +1, as det(R) > 0 this close to SO(3)
        return cls(array), deviation

    def save(self, path: str | Path) -> None:
        """Write the matrix as text (atomically: a failed write keeps the file that was there)."""
        from regpipe.files import atomic_write

        try:
            with atomic_write(path, "wb") as stream:
                np.savetxt(stream, self.matrix, fmt="%.17g")
        except OSError as exc:
            raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None

    # parts and conversions --------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:3, 3]

    def as_rotvec(self, *, degrees: bool = False) -> np.ndarray:
        return _rotation().from_matrix(self.rotation).as_rotvec(degrees=degrees)

    def as_quaternion(self) -> np.ndarray:
        """Unit quaternion (x, y, z, w)."""
        return _rotation().from_matrix(self.rotation).as_quat()

    @property
    def angle_deg(self) -> float:
        """Rotation angle in degrees, in [0, 180]."""
        return float(_rotation().from_matrix(self.rotation).magnitude() * 180.0 / np.pi)

    # algebra ----------------------------------------------------------------
    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        """Composition: ``(a @ b).apply(x) == a.apply(b.apply(x))``."""
        if not isinstance(other, RigidTransform):
            return NotImplemented
        return RigidTransform(self.matrix @ other.matrix)

    def compose(self, other: RigidTransform) -> RigidTransform:
        return self @ other

    def inverse(self) -> RigidTransform:
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation.T
        matrix[:3, 3] = -self.rotation.T @ self.translation
        return RigidTransform(matrix)

    def apply(self, points) -> np.ndarray:
        """Move N x 3 points (or one 3-vector); returns a new array."""
        try:
            points = np.asarray(points, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"apply: expected N x 3 numbers ({exc})") from None
        if points.shape[-1:] != (3,) or points.ndim > 2:
            raise InputError(f"apply: expected N x 3 points or one 3-vector, got shape {points.shape}")
        return points @ self.rotation.T + self.translation

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.6g}" for v in self.translation)
        return f"RigidTransform(angle={self.angle_deg:.6g} deg, translation=[{t}])"

    def tolist(self) -> list[list[float]]:
        return self.matrix.tolist()


# --------------------------------------------------------------------------- matrices as published

#: Largest deviation from orthonormality (max |R^T R - I|) accepted in a *published* matrix's rotation block: one read
#: from a benchmark's files or given by a user (``regpipe run --ground-truth/--init``, bench problems).  Published
#: ground truths are printed to 6-9 digits and drift further: 3DMatch's gt.log matrices, PCL's test matrices and
#: OverlapPredator's configs are orthonormal only to 1e-5..1e-4.  Such a block is projected onto SO(3); beyond this
#: it is not a rotation (a scale, a shear, the wrong numbers) and is refused as the strict constructor refuses it.
PUBLISHED_TOL = 1e-3


def orthonormality_deviation(rotation) -> float:
    """max |R^T R - I| of a 3 x 3 block: 0 for a rotation, about 2e for one whose entries are off by e."""
    rotation = np.asarray(rotation, dtype=np.float64)
    return float(np.abs(rotation.T @ rotation - np.eye(3)).max())


def projection_note(what: str, deviation: float) -> str | None:
    """The line that says a published matrix was projected onto SO(3), and by how much; None when it was not."""
    if deviation <= ORTHONORMAL_TOL:
        return None
    return (f"{what}: rotation block orthonormal only to {deviation:.2g} (max |R^T R - I|); "
            f"projected onto SO(3) (entries moved by about {deviation / 2:.1g})")


def read_published(path: str | Path, tolerance: float = PUBLISHED_TOL) -> tuple[RigidTransform, str | None]:
    """A transform file as published: a 4 x 4 text matrix (or 3 x 4, the last row 0 0 0 1 implied), its rotation
    block projected onto SO(3) when it is orthonormal only within ``tolerance``; and the note saying so (None when
    the block was orthonormal already).  Errors name the file, in one line."""
    path = Path(path)
    matrix = _matrix_in(path)
    if matrix.shape == (3, 4):
        matrix = np.vstack([matrix, _LAST_ROW])
    try:
        transform, deviation = RigidTransform.from_published(matrix, tolerance)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    return transform, projection_note(str(path), deviation)


def _matrix_in(path: Path) -> np.ndarray:
    """The numbers of a transform text file as a 2-D array (its shape is the caller's to check); errors name it."""
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: a byte-order mark some editors write
    except OSError as exc:
        raise InputError(f"{path}: cannot read transform file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (a 4 x 4 matrix of numbers was expected)") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns on empty input; the shape check below says it
            matrix = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{path}: not a 4 x 4 matrix of numbers ({one_line(exc)})") from None
    if not matrix.size:
        raise InputError(f"{path}: holds no numbers (a 4 x 4 matrix was expected)")
    return matrix
