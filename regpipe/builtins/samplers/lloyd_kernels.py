"""Compiled loops of the Lloyd sampler (numba), each a single pass over the points or the sites.

Imported on first use of the sampler, so loading the plugin does not pay numba's start-up.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from regpipe.kit.threads import run_ranges


def assign_from_graph(samples, sites, site_of, distance2, second, slack, neighbours, radius):
    """Move every sample to its nearest site, looking only near the site it had; in place.

    Three bounds settle a sample without a full search:

    - ``second[i]`` is a lower bound on the sample's distance to every site but its
      own, from its last assignment; no site has moved more than ``slack`` since, so
      ``second[i] - slack`` still is one (Hamerly's bound).  A sample no farther from
      its own site than that keeps it.
    - A sample within half the distance from its site to the site's nearest other
      site keeps it too (Elkan's bound).
    - Otherwise the site's graph neighbours are searched: ``neighbours[s]`` lists
      sites near s, and every site outside the list lies at least ``radius[s]`` from
      s, so at least ``radius[s] - |p - s|`` from the sample p.  The best in the list
      is the nearest whenever it is within that distance.

    Returns a mask of the samples none of the bounds settled: they need a full search.
    """
    half_gap = np.empty(sites.shape[0])
    run_ranges(lambda first, last: _half_gaps(sites, neighbours, radius, half_gap, first, last), sites.shape[0],
               grain=4096)
    unsure = np.zeros(samples.shape[0], dtype=np.bool_)
    run_ranges(lambda first, last: _assign_rows(samples, sites, site_of, distance2, second, slack, neighbours, radius,
                                                half_gap, unsure, first, last), samples.shape[0], grain=4096)
    return unsure


@njit(nogil=True, cache=True)
def _half_gaps(sites, neighbours, radius, half_gap, first, last):
    """Half the distance from each site (first..last-1) to its nearest graph neighbour, at most half its radius."""
    width = neighbours.shape[1]
    for a in range(first, last):
        gap = radius[a]
        for k in range(width):
            s = neighbours[a, k]
            if s != a:
                dx, dy, dz = sites[s, 0] - sites[a, 0], sites[s, 1] - sites[a, 1], sites[s, 2] - sites[a, 2]
                gap = min(gap, math.sqrt(dx * dx + dy * dy + dz * dz))
        half_gap[a] = 0.5 * gap


@njit(nogil=True, cache=True)
def _assign_rows(samples, sites, site_of, distance2, second, slack, neighbours, radius, half_gap, unsure, first, last):
    """Samples first..last-1 of :func:`assign_from_graph`."""
    width = neighbours.shape[1]
    for i in range(first, last):
        x, y, z = samples[i, 0], samples[i, 1], samples[i, 2]
        own = site_of[i]
        dx, dy, dz = x - sites[own, 0], y - sites[own, 1], z - sites[own, 2]
        own_d2 = dx * dx + dy * dy + dz * dz
        to_own = math.sqrt(own_d2)
        lower = max(second[i] - slack, 2.0 * half_gap[own] - to_own)
        if to_own <= lower:
            distance2[i] = own_d2
            second[i] = lower
            continue
        best, best_d2, next_d2 = own, own_d2, np.inf
        for k in range(width):
            s = neighbours[own, k]
            if s == own:
                continue
            dx, dy, dz = x - sites[s, 0], y - sites[s, 1], z - sites[s, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best_d2:
                best, best_d2, next_d2 = s, d2, best_d2
            elif d2 < next_d2:
                next_d2 = d2
        outside = radius[own] - to_own
        site_of[i] = best
        distance2[i] = best_d2
        if math.sqrt(best_d2) > outside:
            unsure[i] = True
            second[i] = 0.0
        else:
            second[i] = min(math.sqrt(next_d2), outside)


@njit(cache=True)
def damp_steps(sites, new, last_step, scale):
    """Damp the steps from ``sites`` to ``new`` in place; return each site's step length.

    A step against the site's last (non-zero) step halves the site's step size, any
    other step doubles it back, up to a full step.
    """
    moved = np.zeros(sites.shape[0])
    for s in range(sites.shape[0]):
        sx, sy, sz = new[s, 0] - sites[s, 0], new[s, 1] - sites[s, 1], new[s, 2] - sites[s, 2]
        if sx == 0.0 and sy == 0.0 and sz == 0.0:
            continue
        if sx * last_step[s, 0] + sy * last_step[s, 1] + sz * last_step[s, 2] < 0.0:
            scale[s] *= 0.5
        else:
            scale[s] = min(1.0, 2.0 * scale[s])
        if scale[s] < 1.0:
            sx, sy, sz = sx * scale[s], sy * scale[s], sz * scale[s]
            new[s, 0], new[s, 1], new[s, 2] = sites[s, 0] + sx, sites[s, 1] + sy, sites[s, 2] + sz
        last_step[s, 0], last_step[s, 1], last_step[s, 2] = sx, sy, sz
        moved[s] = math.sqrt(sx * sx + sy * sy + sz * sz)
    return moved


@njit(cache=True)
def advance(sites, new, drift):
    """Move ``sites`` to ``new`` in place, adding each move to ``drift``; return the longest move."""
    longest = 0.0
    for s in range(sites.shape[0]):
        dx, dy, dz = new[s, 0] - sites[s, 0], new[s, 1] - sites[s, 1], new[s, 2] - sites[s, 2]
        step = math.sqrt(dx * dx + dy * dy + dz * dz)
        drift[s] += step
        longest = max(longest, step)
        sites[s, 0], sites[s, 1], sites[s, 2] = new[s, 0], new[s, 1], new[s, 2]
    return longest


CHUNKS = 4  # fixed, so that sums come out bit-identical whatever the number of threads
PARALLEL_SAMPLES = 8192  # samples from which the chunks run on threads


def cell_centroids(samples, weights, site_of, sites):
    """Weighted centroid of each site's cell (the site itself for a weightless cell), and which cells hold weight."""
    count, size = sites.shape[0], samples.shape[0]
    partial = np.zeros((CHUNKS, count, 4))
    run_ranges(lambda first, last: _cell_sums(samples, weights, site_of, partial, first, last), CHUNKS,
               grain=1 if size >= PARALLEL_SAMPLES else CHUNKS)
    new = sites.copy()
    filled = np.zeros(count, dtype=np.bool_)
    run_ranges(lambda first, last: _centroids(partial, new, filled, first, last), count, grain=4096)
    return new, filled


@njit(nogil=True, cache=True)
def _cell_sums(samples, weights, site_of, partial, first, last):
    """Chunks first..last-1 of the samples: each cell's weighted coordinate sums and weight, per chunk."""
    size = samples.shape[0]
    step = (size + CHUNKS - 1) // CHUNKS
    for c in range(first, last):
        for i in range(c * step, min(size, (c + 1) * step)):
            s, w = site_of[i], weights[i]
            partial[c, s, 0] += w * samples[i, 0]
            partial[c, s, 1] += w * samples[i, 1]
            partial[c, s, 2] += w * samples[i, 2]
            partial[c, s, 3] += w


@njit(nogil=True, cache=True)
def _centroids(partial, new, filled, first, last):
    """Sites first..last-1: the chunks' sums added in chunk order (the same bits on any thread count)."""
    for s in range(first, last):
        x, y, z, mass = 0.0, 0.0, 0.0, 0.0
        for c in range(CHUNKS):
            x += partial[c, s, 0]
            y += partial[c, s, 1]
            z += partial[c, s, 2]
            mass += partial[c, s, 3]
        if mass > 0.0:
            filled[s] = True
            new[s, 0], new[s, 1], new[s, 2] = x / mass, y / mass, z / mass


def project_sites(sites, closest, filled, mode, plane_of, plane_centres, plane_normals, inputs, origin):
    """Put each filled cell's site back on the surface, in place.

    ``closest[s]`` is the cell's sample nearest the site.  ``mode`` 1: onto that
    sample's plane (``plane_centres``, ``plane_normals``); 2: onto its input point.
    """
    run_ranges(lambda first, last: _project_rows(sites, closest, filled, mode, plane_of, plane_centres, plane_normals,
                                                 inputs, origin, first, last), sites.shape[0], grain=4096)


@njit(nogil=True, cache=True)
def _project_rows(sites, closest, filled, mode, plane_of, plane_centres, plane_normals, inputs, origin, first, last):
    for s in range(first, last):
        i = closest[s]
        if not filled[s] or i < 0:
            continue
        if mode == 1:
            q = plane_of[i]
            offset = 0.0
            for j in range(3):
                offset += (sites[s, j] - plane_centres[q, j]) * plane_normals[q, j]
            for j in range(3):
                sites[s, j] -= offset * plane_normals[q, j]
        else:
            o = origin[i]
            for j in range(3):
                sites[s, j] = inputs[o, j]


def closest_in_cell(samples, site_of, points):
    """For each site, its cell's sample closest to ``points[site]`` (-1 for an empty cell)."""
    count, size = points.shape[0], samples.shape[0]
    best = np.full((CHUNKS, count), -1, dtype=np.int64)
    best_d2 = np.full((CHUNKS, count), np.inf)
    run_ranges(lambda first, last: _closest_chunks(samples, site_of, points, best, best_d2, first, last), CHUNKS,
               grain=1 if size >= PARALLEL_SAMPLES else CHUNKS)
    closest = np.empty(count, dtype=np.int64)
    run_ranges(lambda first, last: _closest_merge(best, best_d2, closest, first, last), count, grain=4096)
    return closest


@njit(nogil=True, cache=True)
def _closest_chunks(samples, site_of, points, best, best_d2, first, last):
    size = samples.shape[0]
    step = (size + CHUNKS - 1) // CHUNKS
    for c in range(first, last):
        for i in range(c * step, min(size, (c + 1) * step)):
            s = site_of[i]
            dx = samples[i, 0] - points[s, 0]
            dy = samples[i, 1] - points[s, 1]
            dz = samples[i, 2] - points[s, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best_d2[c, s]:
                best_d2[c, s] = d2
                best[c, s] = i


@njit(nogil=True, cache=True)
def _closest_merge(best, best_d2, closest, first, last):
    for s in range(first, last):
        i, top = best[0, s], best_d2[0, s]
        for c in range(1, CHUNKS):
            if best_d2[c, s] < top:
                i, top = best[c, s], best_d2[c, s]
        closest[s] = i


@njit(nogil=True, cache=True)
def neighbourhood_frames_rows(points, neighbours, centres, values, frames, first, last):
    """Rows first..last-1 of :func:`neighbourhood_frames`, into its arrays."""
    k = neighbours.shape[1]
    a = np.empty((3, 3))
    for i in range(first, last):
        c0 = c1 = c2 = 0.0
        for j in range(k):
            row = neighbours[i, j]
            c0 += points[row, 0]
            c1 += points[row, 1]
            c2 += points[row, 2]
        c0, c1, c2 = c0 / k, c1 / k, c2 / k
        for r in range(3):
            for q in range(3):
                a[r, q] = 0.0
        for j in range(k):
            row = neighbours[i, j]
            d0, d1, d2 = points[row, 0] - c0, points[row, 1] - c1, points[row, 2] - c2
            a[0, 0] += d0 * d0
            a[0, 1] += d0 * d1
            a[0, 2] += d0 * d2
            a[1, 1] += d1 * d1
            a[1, 2] += d1 * d2
            a[2, 2] += d2 * d2
        a[1, 0], a[2, 0], a[2, 1] = a[0, 1], a[0, 2], a[1, 2]
        for r in range(3):
            for q in range(3):
                a[r, q] /= k
        centres[i, 0], centres[i, 1], centres[i, 2] = c0, c1, c2
        lam, vec = symmetric_eigen(a)
        for r in range(3):
            values[i, r] = lam[r]
            for q in range(3):
                frames[i, r, q] = vec[r, q]


def neighbourhood_frames(points, neighbours):
    """Centroid, eigenvalues (descending) and eigenvectors (rows) of each point's neighbourhood covariance."""
    count = neighbours.shape[0]
    centres = np.empty((count, 3))
    values = np.empty((count, 3))
    frames = np.empty((count, 3, 3))
    run_ranges(lambda first, last: neighbourhood_frames_rows(points, neighbours, centres, values, frames, first, last),
               count, grain=2048)
    return centres, values, frames


@njit(cache=True)
def symmetric_eigen(a):
    """Eigenvalues (descending) and orthonormal eigenvectors (rows) of a symmetric 3 x 3 matrix.

    Cyclic Jacobi rotations in plain loops (no numpy calls: it compiles in a fraction of the time the closed form
    with vector operations took); a repeated eigenvalue gets an orthonormal basis of its eigenspace.
    """
    m = np.empty((3, 3))
    v = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            m[r, c] = a[r, c]
            v[r, c] = 1.0 if r == c else 0.0
    for _ in range(50):
        off = m[0, 1] * m[0, 1] + m[0, 2] * m[0, 2] + m[1, 2] * m[1, 2]
        if off == 0.0 or off <= 1e-32 * (m[0, 0] * m[0, 0] + m[1, 1] * m[1, 1] + m[2, 2] * m[2, 2]):
            break
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            if m[p, q] == 0.0:
                continue
            theta = (m[q, q] - m[p, p]) / (2.0 * m[p, q])
            t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            cos = 1.0 / math.sqrt(t * t + 1.0)
            sin = t * cos
            for k in range(3):
                x, y = m[k, p], m[k, q]
                m[k, p], m[k, q] = cos * x - sin * y, sin * x + cos * y
            for k in range(3):
                x, y = m[p, k], m[q, k]
                m[p, k], m[q, k] = cos * x - sin * y, sin * x + cos * y
            for k in range(3):
                x, y = v[k, p], v[k, q]
                v[k, p], v[k, q] = cos * x - sin * y, sin * x + cos * y
    order = np.empty(3, np.int64)  # by descending eigenvalue (three elements: insertion)
    for c in range(3):
        order[c] = c
    for i in range(1, 3):
        j = i
        while j > 0 and m[order[j], order[j]] > m[order[j - 1], order[j - 1]]:
            order[j], order[j - 1] = order[j - 1], order[j]
            j -= 1
    lam = np.empty(3)
    vec = np.empty((3, 3))
    for i in range(3):
        lam[i] = m[order[i], order[i]]
        for k in range(3):
            vec[i, k] = v[k, order[i]]
    return lam, vec


@njit(cache=True)
def farthest_points(samples, count, start, low, high):
    """Rows of ``count`` samples in farthest-point order from ``start`` (each the farthest from those before),
    and for every sample the position in that order of the chosen sample nearest to it.

    Distances to the chosen set live per sample; a uniform grid over the box
    ``low``..``high`` limits each update to the cells that the new point can bring
    closer (samples outside the box go to its border cells, which reach to infinity),
    and a max-tree over the occupied cells finds the next farthest sample.  Chosen
    samples are marked -1 so that coincident samples are still taken once each.
    """
    size = samples.shape[0]
    extent = high - low
    floor_extent = max(extent.max() * 1e-3, 1e-300)
    volume = 1.0
    for j in range(3):
        volume *= max(extent[j], floor_extent)
    edge = (volume / size) ** (1.0 / 3.0)
    if not edge > 0.0:  # every sample at one spot (or a box too small to measure)
        edge = 1.0
    dims = np.empty(3, np.int64)
    for j in range(3):
        dims[j] = int(extent[j] / edge) + 1
    cell = np.empty(size, np.int64)
    for i in range(size):
        c = 0
        for j in range(3):
            q = min(max(int(math.floor((samples[i, j] - low[j]) / edge)), 0), dims[j] - 1)
            c = c * dims[j] + q
        cell[i] = c
    cells = dims[0] * dims[1] * dims[2]
    order = np.argsort(cell, kind="mergesort")
    start_of = np.zeros(cells + 1, np.int64)
    for i in range(size):
        start_of[cell[i] + 1] += 1
    for c in range(cells):
        start_of[c + 1] += start_of[c]
    # max-tree over the occupied cells
    slot = np.full(cells, -1, np.int64)
    occupied = 0
    for c in range(cells):
        if start_of[c + 1] > start_of[c]:
            slot[c] = occupied
            occupied += 1
    leaves = 1
    while leaves < occupied:
        leaves *= 2
    tree = np.full(2 * leaves, -np.inf)
    owner = np.empty(occupied, np.int64)
    for c in range(cells):
        if slot[c] >= 0:
            owner[slot[c]] = c
            tree[leaves + slot[c]] = np.inf
    for node in range(leaves - 1, 0, -1):
        tree[node] = max(tree[2 * node], tree[2 * node + 1])
    distance = np.full(size, np.inf)
    nearest = np.zeros(size, np.int64)
    chosen = np.empty(count, np.int64)
    pick = start
    for t in range(count):
        chosen[t] = pick
        x0, x1, x2 = samples[pick, 0], samples[pick, 1], samples[pick, 2]
        reach = tree[1]  # no sample is farther than this from the chosen set
        lo0, hi0 = _slab_range(x0, reach, low[0], edge, dims[0])
        lo1, hi1 = _slab_range(x1, reach, low[1], edge, dims[1])
        lo2, hi2 = _slab_range(x2, reach, low[2], edge, dims[2])
        for a in range(lo0, hi0 + 1):
            g0 = _gap(x0, low[0], edge, a, dims[0])
            for b in range(lo1, hi1 + 1):
                g1 = _gap(x1, low[1], edge, b, dims[1])
                row = (a * dims[1] + b) * dims[2]
                for d in range(lo2, hi2 + 1):
                    c = row + d
                    s = slot[c]
                    if s < 0:
                        continue
                    g2 = _gap(x2, low[2], edge, d, dims[2])
                    current = tree[leaves + s]
                    if g0 * g0 + g1 * g1 + g2 * g2 >= current * current and current < np.inf:
                        continue  # the whole cell is at least as close to the chosen set already
                    top = -np.inf
                    for r in range(start_of[c], start_of[c + 1]):
                        i = order[r]
                        if distance[i] >= 0.0:
                            e0, e1, e2 = samples[i, 0] - x0, samples[i, 1] - x1, samples[i, 2] - x2
                            gap = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                            if gap < distance[i]:
                                distance[i] = gap
                                nearest[i] = t
                        if distance[i] > top:
                            top = distance[i]
                    if top != current:
                        node = leaves + s
                        tree[node] = top
                        node //= 2
                        while node >= 1:
                            tree[node] = max(tree[2 * node], tree[2 * node + 1])
                            node //= 2
        distance[pick] = -1.0
        nearest[pick] = t
        s = slot[cell[pick]]
        top = -np.inf
        c = owner[s]
        for r in range(start_of[c], start_of[c + 1]):
            if distance[order[r]] > top:
                top = distance[order[r]]
        node = leaves + s
        tree[node] = top
        node //= 2
        while node >= 1:
            tree[node] = max(tree[2 * node], tree[2 * node + 1])
            node //= 2
        if t + 1 == count:
            break
        node = 1
        while node < leaves:
            node = 2 * node if tree[2 * node] >= tree[2 * node + 1] else 2 * node + 1
        c = owner[node - leaves]
        best = -np.inf
        for r in range(start_of[c], start_of[c + 1]):
            i = order[r]
            if distance[i] > best:
                best = distance[i]
                pick = i
    return chosen, nearest


@njit(cache=True)
def _gap(x, low, edge, index, cells):
    """Distance along one axis from x to grid slab ``index`` (border slabs reach to infinity)."""
    below = low + index * edge if index > 0 else -np.inf
    above = low + (index + 1) * edge if index < cells - 1 else np.inf
    return max(0.0, below - x, x - above)


@njit(cache=True)
def _slab_range(x, reach, low, edge, cells):
    """First and last grid slab along one axis within ``reach`` of x."""
    if not reach < np.inf:
        return 0, cells - 1
    first = int(math.floor((x - reach - low) / edge))
    last = int(math.floor((x + reach - low) / edge))
    return min(max(first, 0), cells - 1), max(min(last, cells - 1), 0)
