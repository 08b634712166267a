"""Decoding the points of a LAS or LAZ file with laspy, in this process or in a child under a memory limit.

LAZ is decoded by lazrs, native code that trusts the compressed stream: a corrupt chunk can make it ask for
gigabytes, and a failed allocation (or a panic on one of its threads) aborts the whole process, which no
``except`` can catch. So regpipe decodes LAZ in a child process (``python -m regpipe.io.las_decoder``) whose
address space is limited to what the header says the points need, with room to spare; the child's crash is then one
InputError in the parent. Plain LAS is decoded by numpy from a header already checked against the file's size,
in this process.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from regpipe.errors import InputError, reason
from regpipe.io.common import NORMAL_FIELDS
from regpipe.memory import address_space_used

#: Address space a decoding child may use beyond what it holds after starting, besides its points: laspy,
#: lazrs's threads and their buffers.
BASE_BUDGET = 1 << 30
#: ... and per byte of decoded point records: the records, then x y z (and normals) as float64 columns.
BUDGET_PER_BYTE = 6
_REFUSED = 3  # the child's exit status for a file it could not decode; its message is on stderr


def decode(path: Path) -> np.ndarray:
    """x y z (then normal_x normal_y normal_z, where the file has those extra dimensions) as an N x 3 or N x 6
    float64 table; a file laspy cannot decode is an InputError."""
    import laspy

    try:
        with laspy.open(path) as reader:
            count = reader.header.point_count
            las = reader.read()
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as exc:  # lazrs reports a corrupt stream as a Rust panic: a BaseException
        raise InputError(f"{path}: cannot decode ({reason(exc)})") from None
    if len(las.points) != count:
        raise InputError(f"{path}: LAS header promises {count} points, the file holds {len(las.points)}")
    columns = [np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]
    if all(n in set(las.point_format.extra_dimension_names) for n in NORMAL_FIELDS):
        columns += [np.asarray(las[n], dtype=np.float64) for n in NORMAL_FIELDS]
    return np.column_stack(columns).astype(np.float64, copy=False)


def decode_in_child(path: Path, decoded_bytes: int) -> np.ndarray:
    """:func:`decode` in a child process limited to :data:`BASE_BUDGET` + :data:`BUDGET_PER_BYTE` x
    ``decoded_bytes`` of address space; a crash, or a file that needs more, is an InputError."""
    budget = BASE_BUDGET + BUDGET_PER_BYTE * decoded_bytes
    # one malloc arena per thread reserves 64 MB of address space each: two are plenty for a decoder
    environ = {**os.environ, "MALLOC_ARENA_MAX": "2", "RUST_BACKTRACE": "0"}
    with tempfile.TemporaryDirectory(prefix="regpipe-las-") as folder:
        out = Path(folder) / "points.npy"
        child = subprocess.run([sys.executable, "-m", "regpipe.io.las_decoder", str(path), str(out), str(budget)],
                               stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               env=environ)
        message = child.stderr.decode("utf-8", "replace").strip().splitlines()
        if child.returncode == 0:
            return np.load(out)
    if child.returncode == _REFUSED and message:
        raise InputError(message[-1])
    if child.returncode < 0:
        how = f"crashed ({signal.Signals(-child.returncode).name})"
    else:
        how = f"failed (exit status {child.returncode})"
    said = next((line for line in message if "memory allocation" in line), message[-1] if message else "")
    raise InputError(f"{path}: the LAZ decoder {how} on this file, which is corrupt or needs more than its "
                     f"{budget / 2**30:.1f} GB memory budget{f' ({said})' if said else ''}")


def _limit_address_space(budget: int) -> None:
    """Allow this process ``budget`` bytes of address space beyond what it uses now (Linux; elsewhere, no limit)."""
    try:
        import resource
    except ImportError:
        return
    used = address_space_used()
    if used is not None:
        resource.setrlimit(resource.RLIMIT_AS, (used + budget, used + budget))


def main(argv: list[str]) -> int:
    path, out, budget = Path(argv[0]), argv[1], int(argv[2])
    import laspy  # noqa: F401 - imported before the limit, which bounds decoding alone

    _limit_address_space(budget)
    try:
        table = decode(path)
        np.save(out, table)
    except InputError as exc:
        print(exc, file=sys.stderr)
        return _REFUSED
    except MemoryError:
        print(f"{path}: decoding needs more than its memory budget of {budget / 2**30:.1f} GB", file=sys.stderr)
        return _REFUSED
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
