"""The voxel sampler's kernel: each point's cell key, then one pass hashing the keys and summing each voxel.

Kept apart from basic.py so that importing the samplers does not import numba.  Small on purpose (a first
run in seconds): five small compiled functions and a Python driver that grows the hash table, about 2 s to compile
with an empty NUMBA_CACHE_DIR on the 2-core machine, loaded from numba's cache (``cache=True``) afterwards; done in
VoxelSampler.warm_up, which the pipeline times apart.  Serial: the pass takes a few milliseconds on a 300k-point
cloud (4-6 ms measured, against 6-22 ms for Open3D); a parallel one was not tried (2 shared cores, and numba's
OpenMP layer is what fights Open3D's, docs/benchmarks.md "Libraries in one process").

The numbers are those of the numpy path it replaced (np.unique of the combined keys, np.bincount of the
coordinates): the same cells (``floor((p - origin) / size)``: the same IEEE operations in the same order, no
fastmath), the voxels in key order (x, then y, then z cell: the keys' argsort at the end), and each voxel's sums
added in point order from 0.0, as bincount adds them, so the centroids are bitwise the same
(tests/test_samplers.py checks them against a plain numpy reference).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_EMPTY = -1
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # Fibonacci hashing: the key times 2^64 / phi, its top bits the slot


@njit(cache=True, nogil=True)
def _add(points, normals, with_normals, cell_keys, table_keys, table_ids, keys, m, counts, sums, normal_sums, start):
    """Add points ``start`` on to their voxels' sums, numbering new voxels by first appearance, until the table
    would be over half full; the point reached and the voxels numbered.

    Most points lie in the previous point's voxel: such a run is summed in registers, starting from the voxel's
    sums and stored back when it ends (the same additions in the same order as one at a time in memory, without
    waiting on a store per point).
    """
    mask = table_keys.shape[0] - 1
    shift = np.uint64(64 - _bits(mask + 1))
    held = min(table_keys.shape[0] // 2, counts.shape[0])  # half full at most
    last_key, v = _EMPTY, 0
    count, x, y, z, nx, ny, nz = 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for i in range(start, points.shape[0]):
        key = cell_keys[i]
        if key != last_key:
            if last_key != _EMPTY:  # the run ends: its sums back into the voxel's
                counts[v], sums[v, 0], sums[v, 1], sums[v, 2] = count, x, y, z
                if with_normals:
                    normal_sums[v, 0], normal_sums[v, 1], normal_sums[v, 2] = nx, ny, nz
            s = np.int64((np.uint64(key) * _GOLDEN) >> shift)
            while True:  # linear probing
                found = table_keys[s]
                if found == key:
                    v = table_ids[s]
                    break
                if found == _EMPTY:
                    if m == held:
                        return i, m
                    table_keys[s], table_ids[s], keys[m] = key, m, key
                    v = m
                    m += 1
                    break
                s = (s + 1) & mask
            last_key = key
            count, x, y, z = counts[v], sums[v, 0], sums[v, 1], sums[v, 2]
            if with_normals:
                nx, ny, nz = normal_sums[v, 0], normal_sums[v, 1], normal_sums[v, 2]
        count += 1  # in point order from 0.0, as np.bincount adds them
        x += points[i, 0]
        y += points[i, 1]
        z += points[i, 2]
        if with_normals:
            nx += normals[i, 0]
            ny += normals[i, 1]
            nz += normals[i, 2]
    if last_key != _EMPTY:
        counts[v], sums[v, 0], sums[v, 1], sums[v, 2] = count, x, y, z
        if with_normals:
            normal_sums[v, 0], normal_sums[v, 1], normal_sums[v, 2] = nx, ny, nz
    return points.shape[0], m


@njit(cache=True, nogil=True)
def _cell_keys(points, origin, size, extent):
    """Each point's cell key, (x * ey + y) * ez + z of the cell numpy's floor((points - origin) / size) gives.

    Two plain loops over the flat coordinates, which the compiler turns into vector instructions (4x faster
    than one loop doing a point at a time, and than the branches of _add)."""
    n = points.shape[0]
    flat = points.reshape(-1)
    cells = np.empty(3 * n)
    o0, o1, o2 = origin[0], origin[1], origin[2]
    for i in range(n):
        cells[3 * i] = np.floor((flat[3 * i] - o0) / size)
        cells[3 * i + 1] = np.floor((flat[3 * i + 1] - o1) / size)
        cells[3 * i + 2] = np.floor((flat[3 * i + 2] - o2) / size)
    keys = np.empty(n, np.int64)
    ey, ez = extent[1], extent[2]
    for i in range(n):
        keys[i] = (np.int64(cells[3 * i]) * ey + np.int64(cells[3 * i + 1])) * ez + np.int64(cells[3 * i + 2])
    return keys


@njit(cache=True, nogil=True)
def _bits(slots):
    bits = 0
    while (1 << bits) < slots:
        bits += 1
    return bits


@njit(cache=True, nogil=True)
def _rehash(keys, m, table_keys, table_ids):
    """Put the first ``m`` keys into an empty table (keys _EMPTY): each key's slot, and its number there."""
    mask = table_keys.shape[0] - 1
    shift = np.uint64(64 - _bits(mask + 1))
    for j in range(m):
        s = np.int64((np.uint64(keys[j]) * _GOLDEN) >> shift)
        while table_keys[s] != _EMPTY:
            s = (s + 1) & mask
        table_keys[s], table_ids[s] = keys[j], j


def voxel_sums(points, normals, origin, size, extent):
    """Per voxel (in key order) its point count and the sums of its points, and of its normals (None: empty).

    ``points`` and ``normals`` read-only C-ordered float64 N x 3 (one compiled signature); ``origin`` float64
    (3,), ``extent`` int64 (3,) cells per axis.
    """
    n = len(points)
    with_normals = normals is not None
    cell_keys = _cell_keys(points, origin, size, extent)
    slots, m, done = 1 << 12, 0, 0
    keys = np.empty(0, np.int64)  # the distinct keys, in the order of first appearance
    counts, sums, normal_sums = np.empty(0, np.int64), np.empty((0, 3)), np.empty((0, 3))
    while True:
        held = min(slots // 2, n)  # the voxels the table may number: it is kept at most half full
        keys, counts, sums = _grown(keys, held, m), _grown(counts, held, m), _grown(sums, held, m)
        if with_normals:
            normal_sums = _grown(normal_sums, held, m)
        table_keys, table_ids = np.full(slots, _EMPTY, np.int64), np.empty(slots, np.int32)
        _rehash(keys, m, table_keys, table_ids)
        done, m = _add(points, normals if with_normals else points, with_normals, cell_keys, table_keys, table_ids,
                       keys, m, counts, sums, normal_sums, done)
        if done == n:
            break
        slots *= 2  # half full: twice the slots, the keys put in again
    order = np.argsort(keys[:m])  # the voxels in key order (the keys are distinct)
    return counts[order], sums[order], normal_sums[order] if with_normals else None


def _grown(array, rows, kept):
    """``array`` with ``rows`` rows, its first ``kept`` rows copied and the others zero."""
    out = np.zeros((rows,) + array.shape[1:], array.dtype)
    out[:kept] = array[:kept]
    return out


@njit(cache=True, nogil=True)
def bounds(points):
    """The points' smallest and largest coordinate on each axis (numpy's min(axis=0) on an N x 3 array is
    several times slower than the rest of the sampler)."""
    lx = hx = points[0, 0]
    ly = hy = points[0, 1]
    lz = hz = points[0, 2]
    for i in range(1, points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        lx, hx, ly, hy, lz, hz = min(lx, x), max(hx, x), min(ly, y), max(hy, y), min(lz, z), max(hz, z)
    return np.array([lx, ly, lz]), np.array([hx, hy, hz])
