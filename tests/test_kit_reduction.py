"""regpipe.kit.reduction: the pair walk with each registrar's factor against plain numpy, and a plugin's own factor."""

import numpy as np
import pytest
from numba import njit
from numba.core.errors import TypingError

from regpipe.builtins.registrars.gicp import _gicp_system
from regpipe.builtins.registrars.icp import _pair_moments
from regpipe.builtins.registrars.icp_plane import _plane_system
from regpipe.kit.reduction import MIN_CHUNK, PARALLEL_PAIRS, local_array, reduce_pairs, sum_pairs
from regpipe.kit.robust import KERNEL_IDS

SIZES = [0, 7, 3 * MIN_CHUNK + 5, 40 * MIN_CHUNK + 3, PARALLEL_PAIRS + 11]  # empty, one chunk, a few, the most, on threads


def pairs(m: int, n: int = 300, seed: int = 0):
    """Moved source points, target points, rows with misses (-1) and broken rows (< -1, >= n), and the broken count."""
    rng = np.random.default_rng(seed)
    target = rng.normal(size=(n, 3)) + 5.0
    moved = rng.normal(size=(m, 3)) + 5.0
    rows = rng.integers(0, n, m)
    kind = rng.random(m)
    rows[kind < 0.1] = -1
    broken = (kind >= 0.1) & (kind < 0.15)
    rows[broken] = np.where(rng.random(broken.sum()) < 0.5, n + rng.integers(0, 5, broken.sum()),
                            -2 - rng.integers(0, 5, broken.sum()))
    return moved, target, rows.astype(np.int64), int(broken.sum())


def unit_normals(n: int, seed: int):
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    valid = rng.random(n) > 0.1
    return normals, valid


def weights(kernel: str, residual: np.ndarray, scale: float) -> np.ndarray:
    """The IRLS weights, written out in numpy (regpipe.kit.robust's table)."""
    u = np.abs(residual) / scale
    if kernel == "none":
        return np.ones_like(u)
    if kernel == "huber":
        return np.where(u <= 1.0, 1.0, 1.0 / np.maximum(u, 1e-300))
    if kernel == "cauchy":
        return 1.0 / (1.0 + u * u)
    if kernel == "geman-mcclure":
        return 1.0 / (1.0 + u * u) ** 2
    return np.where(u <= 1.0, (1.0 - u * u) ** 2, 0.0)


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x for each row of v: N x 3 x 3."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def close(a, b):
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("m", SIZES)
def test_point_to_point_sums_the_moments_numpy_sums(m):
    moved, target, rows, broken = pairs(m)
    centre = np.array([5.1, 4.9, 5.0])
    totals, kept, bad = _pair_moments(moved, target, rows, centre)
    paired = rows >= 0
    paired &= rows < len(target)
    s, t = moved[paired] - centre, target[rows[paired]] - centre
    expected = np.concatenate([[np.sum((s - t) ** 2)], s.sum(axis=0), t.sum(axis=0), (s.T @ t).ravel()])
    assert (kept, bad) == (paired.sum(), broken)
    assert totals.shape == (16,)
    close(totals, expected)


@pytest.mark.parametrize("kernel", ["none", "huber", "tukey"])
@pytest.mark.parametrize("m", SIZES)
def test_point_to_plane_sums_the_weighted_normal_equations_numpy_sums(m, kernel):
    moved, target, rows, broken = pairs(m, seed=1)
    normals, valid = unit_normals(len(target), 2)
    centre = np.array([5.0, 5.0, 5.0])
    scale = 0.8
    a, b, kept, squared, bad = _plane_system(moved, target, normals, valid, rows, centre, KERNEL_IDS[kernel], scale)
    paired = (rows >= 0) & (rows < len(target))
    paired[paired] &= valid[rows[paired]]
    j = rows[paired]
    s, d = moved[paired] - centre, moved[paired] - target[j]
    n = normals[j]
    r = np.einsum("ij,ij->i", d, n)
    w = weights(kernel, r, scale)
    keep = w > 0
    jac = np.hstack([np.cross(s, n), n])[keep]
    w, r = w[keep], r[keep]
    assert (kept, bad) == (keep.sum(), broken)
    if kernel == "tukey" and m > 100:
        assert 0 < keep.sum() < paired.sum()  # the kernel really rejected pairs
    close(a, (jac * w[:, None]).T @ jac)
    close(b, -(jac * (w * r)[:, None]).sum(axis=0))
    close(squared, np.sum(d[keep] ** 2))
    np.testing.assert_array_equal(a, a.T)


@pytest.mark.parametrize("kernel", ["none", "cauchy", "tukey"])
@pytest.mark.parametrize("m", SIZES)
def test_plane_to_plane_sums_the_gicp_normal_equations_numpy_sums(m, kernel):
    moved, target, rows, broken = pairs(m, n=200, seed=3)
    source_normals, source_valid = unit_normals(m, 4)
    target_normals, target_valid = unit_normals(len(target), 5)
    angle = 0.3
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([5.0, 5.2, 4.8])
    epsilon, scale = 1e-3, 2.5
    a, b, kept, squared, constraints, bad = _gicp_system(
        moved, target, source_normals, source_valid, target_normals, target_valid, rows, rotation, centre, epsilon,
        KERNEL_IDS[kernel], scale)
    paired = (rows >= 0) & (rows < len(target))
    paired[paired] &= target_valid[rows[paired]]
    paired &= source_valid
    j = rows[paired]
    p = moved[paired] - centre
    e = target[j] - centre - p
    w = weights(kernel, np.linalg.norm(e, axis=1), scale)
    keep = w > 0
    p, e, w = p[keep], e[keep], w[keep]
    turned = source_normals[paired][keep] @ rotation.T
    normal = target_normals[j][keep]
    eye = np.eye(3)

    def plane(v):
        return epsilon * np.einsum("ni,nj->nij", v, v) + (eye - np.einsum("ni,nj->nij", v, v))

    info = np.linalg.inv(plane(normal) + plane(turned))
    jac = np.concatenate([skew(p), -np.broadcast_to(eye, (len(p), 3, 3))], axis=2)  # N x 3 x 6
    weighted = w[:, None, None] * np.einsum("nri,nrs,nsj->nij", jac, info, jac)
    assert (kept, bad) == (keep.sum(), broken)
    close(a, weighted.sum(axis=0))
    close(b, -np.einsum("n,nri,nrs,ns->i", w, jac, info, e))
    close(squared, np.sum(e ** 2))
    rows6 = np.hstack([np.cross(p, normal), normal])
    close(constraints, rows6.T @ rows6)
    np.testing.assert_array_equal(constraints, constraints.T)


# A plugin author's own factor: pairs within a radius, the sum of their distances and of their squares.

@njit(inline="always")
def within_radius(acc, source, i, target, j, radius):
    gap = local_array(3, np.float64)  # scratch, free per pair
    for c in range(3):
        gap[c] = source[i, c] - target[j, c]
    squared = gap[0] * gap[0] + gap[1] * gap[1] + gap[2] * gap[2]
    if squared > radius * radius:
        return False
    acc[0] += np.sqrt(squared)
    acc[1] += squared
    return True


@njit(nogil=True, cache=True)
def near_pair_chunks(source, target, rows, radius, partial, counts, first, last):
    reduce_pairs(within_radius, 2, source, target, rows, radius, partial, counts, first, last)


def near_pair_sums(source, target, rows, radius):
    return sum_pairs(near_pair_chunks, 2, len(rows), source, target, rows, radius)


@pytest.mark.parametrize("m", SIZES)
def test_a_plugins_own_factor_runs_on_the_skeleton(m):
    source, target, rows, broken = pairs(m, seed=6)
    radius = 1.5
    totals, kept, bad = near_pair_sums(source, target, rows, radius)
    paired = (rows >= 0) & (rows < len(target))
    distance = np.linalg.norm(source[paired] - target[rows[paired]], axis=1)
    near = distance <= radius
    assert (kept, bad) == (near.sum(), broken)
    close(totals, [distance[near].sum(), np.sum(distance[near] ** 2)])


@njit(cache=True)
def _local_ints(values):
    scratch = local_array(4, np.int64)
    for t in range(4):
        scratch[t] = values[t] * 2
    return scratch.sum()


def test_local_array_takes_a_dtype_and_a_constant_size():
    assert _local_ints(np.arange(4, dtype=np.int64)) == 12

    @njit
    def sized_at_run_time(size):
        return local_array(size, np.float64).shape[0]

    with pytest.raises(TypingError):
        sized_at_run_time(3)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_sums_are_the_same_on_any_number_of_threads(workers):
    source, target, rows, _ = pairs(3 * PARALLEL_PAIRS, seed=8)
    alone = sum_pairs(near_pair_chunks, 2, len(rows), source, target, rows, 1.5, workers=1)
    threaded = sum_pairs(near_pair_chunks, 2, len(rows), source, target, rows, 1.5, workers=workers)
    np.testing.assert_array_equal(alone[0], threaded[0])  # bit for bit: the chunks are added in order
    assert alone[1:] == threaded[1:]
