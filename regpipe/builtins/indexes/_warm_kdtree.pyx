# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""warm-kdtree's kernels, compiled when regpipe is installed: the tree's build and its 1-NN and k-NN searches.

warm_kdtree.py describes the tree and the search; this module is its arithmetic. Every kernel works on one range
(of subtrees, leaves or queries) without the GIL, so the caller runs ranges on threads: there is nothing to
compile at run time and no OpenMP pool to wait on.
"""

from libc.math cimport INFINITY, fabs, nextafter, sqrt
from libc.stdint cimport int64_t
from libc.stdlib cimport free, malloc

import numpy as np


cdef struct Tree:
    const double* sorted_points  # n x 3, the target rows in leaf order
    const double* boxes  # per node: the box of its points (low xyz, high xyz)
    const double* cells  # per node: the box its ancestors' split planes cut out
    const double* frames  # per leaf: centre (3), axes (9, rows), low (3) and high (3) extents along them
    const int64_t* split_dim
    const double* split_value
    const int64_t* order  # target row of each sorted row
    const int64_t* leaf_of  # leaf of each target row
    int64_t n
    int depth
    int64_t internal  # internal nodes: leaf l is node internal + l


# ---- build ----------------------------------------------------------------------------------------------------

cdef inline void _swap_rows(double* work, int64_t* order, int64_t i, int64_t j) noexcept nogil:
    cdef int64_t row = order[i]
    cdef double v
    cdef int c
    order[i] = order[j]
    order[j] = row
    for c in range(3):
        v = work[3 * i + c]
        work[3 * i + c] = work[3 * j + c]
        work[3 * j + c] = v


cdef void _select(int64_t* order, double* work, int dim, int64_t lo, int64_t hi, int64_t k) noexcept nogil:
    """Quickselect on rows lo..hi-1 of ``work`` by coordinate ``dim``, their target rows in ``order`` moved alike:
    afterwards row k is the k-th smallest. The rows themselves move, so every pass reads memory in order."""
    cdef double a, b, c, pivot
    cdef int64_t i, j
    hi -= 1
    while hi > lo:
        a = work[3 * lo + dim]
        b = work[3 * ((lo + hi) >> 1) + dim]
        c = work[3 * hi + dim]
        if (a <= b) == (b <= c):
            pivot = b
        elif (b <= a) == (a <= c):
            pivot = a
        else:
            pivot = c
        i = lo
        j = hi
        while i <= j:
            while work[3 * i + dim] < pivot:
                i += 1
            while work[3 * j + dim] > pivot:
                j -= 1
            if i <= j:
                _swap_rows(work, order, i, j)
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return


cdef void _split(double* work, int64_t* order, double* boxes, int64_t* split_dim, double* split_value,
                 int depth, int64_t n, int level, int64_t rank) noexcept nogil:
    """Box node (level, rank) and, above the leaves, split its rows at their median along the widest axis."""
    cdef int64_t lo = (rank * n) >> level
    cdef int64_t hi = ((rank + 1) * n) >> level
    cdef double low[3]
    cdef double high[3]
    cdef int64_t i, node, mid
    cdef int c, dim
    cdef double v
    for c in range(3):
        low[c] = INFINITY
        high[c] = -INFINITY
    for i in range(lo, hi):
        for c in range(3):
            v = work[3 * i + c]
            if v < low[c]:
                low[c] = v
            if v > high[c]:
                high[c] = v
    node = (<int64_t>1 << level) - 1 + rank
    for c in range(3):
        boxes[6 * node + c] = low[c]
        boxes[6 * node + 3 + c] = high[c]
    if level >= depth:
        return
    mid = ((2 * rank + 1) * n) >> (level + 1)
    if hi - lo == 0:  # an empty node (leaves of one point): nothing to split, any plane keeps the cells right
        split_dim[node] = 0
        split_value[node] = 0.0
        return
    dim = 0  # the widest axis, the first of equals
    for c in range(1, 3):
        if high[c] - low[c] > high[dim] - low[dim]:
            dim = c
    split_dim[node] = dim
    if mid >= hi:  # one row, and the right child gets none: the plane at it, so it lies in the left cell
        split_value[node] = high[dim]
        return
    _select(order, work, dim, lo, hi, mid)
    split_value[node] = work[3 * mid + dim]


def split_levels(double[:, ::1] work, int64_t[::1] order, double[:, ::1] boxes, int64_t[::1] split_dim,
                 double[::1] split_value, int depth, int first_level, int last_level, int64_t first, int64_t last):
    """Split levels first_level..last_level (inclusive) of the subtrees rooted at ranks first..last-1 of
    first_level: the top levels in one call, then disjoint subtrees on threads. ``work`` starts as the target's
    points in the order of ``order`` and ends as them in leaf order (each row moves with its entry of ``order``)."""
    cdef int64_t n = work.shape[0]
    cdef int level
    cdef int64_t width, rank
    with nogil:
        for level in range(first_level, last_level + 1):
            width = <int64_t>1 << (level - first_level)
            for rank in range(first * width, last * width):
                _split(&work[0, 0], &order[0], &boxes[0, 0], &split_dim[0], &split_value[0], depth, n, level,
                       rank)


def leaves_of(const int64_t[::1] order, int depth, int64_t[::1] leaf_of):
    """Each target row's leaf, from the target rows in leaf order."""
    cdef int64_t n = order.shape[0]
    cdef int64_t leaf, i
    with nogil:
        for leaf in range(<int64_t>1 << depth):
            for i in range((leaf * n) >> depth, ((leaf + 1) * n) >> depth):
                leaf_of[order[i]] = leaf


def cells(const int64_t[::1] split_dim, const double[::1] split_value, int depth):
    """Each node's cell: the box its ancestors' split planes cut out of space (closed; ties may sit on a plane).

    Every target point outside a node's subtree lies outside its cell, so a ball inside the cell holds no point
    nearer than the subtree's own.
    """
    cdef int64_t internal = (<int64_t>1 << depth) - 1
    out = np.empty((2 * internal + 1, 6))
    cdef double[:, ::1] cell = out
    cdef int64_t node, left, right
    cdef int c, dim
    with nogil:
        for c in range(3):
            cell[0, c] = -INFINITY
            cell[0, 3 + c] = INFINITY
        for node in range(internal):  # parents come before their children
            dim = <int>split_dim[node]
            left = 2 * node + 1
            right = 2 * node + 2
            for c in range(6):
                cell[left, c] = cell[node, c]
                cell[right, c] = cell[node, c]
            cell[left, 3 + dim] = split_value[node]
            cell[right, dim] = split_value[node]
    return out


cdef void _principal_axes(double* a, double* axes) noexcept nogil:
    """Orthonormal eigenvectors (rows of ``axes``) of the symmetric 3 x 3 ``a`` (overwritten), by cyclic Jacobi."""
    cdef double v[9]
    cdef double off, theta, t, c, s, x, y
    cdef int sweep, pair, p, q, k
    cdef int ps[3]
    cdef int qs[3]
    ps[0] = 0; qs[0] = 1
    ps[1] = 0; qs[1] = 2
    ps[2] = 1; qs[2] = 2
    for k in range(9):
        v[k] = 1.0 if k % 4 == 0 else 0.0
    for sweep in range(10):
        off = a[1] * a[1] + a[2] * a[2] + a[5] * a[5]
        if off <= 1e-30 * (a[0] * a[0] + a[4] * a[4] + a[8] * a[8]):
            break
        for pair in range(3):
            p = ps[pair]
            q = qs[pair]
            if a[3 * p + q] == 0.0:
                continue
            theta = (a[3 * q + q] - a[3 * p + p]) / (2.0 * a[3 * p + q])
            t = (1.0 if theta >= 0 else -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0))
            c = 1.0 / sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):
                x = a[3 * k + p]
                y = a[3 * k + q]
                a[3 * k + p] = c * x - s * y
                a[3 * k + q] = s * x + c * y
            for k in range(3):
                x = a[3 * p + k]
                y = a[3 * q + k]
                a[3 * p + k] = c * x - s * y
                a[3 * q + k] = s * x + c * y
            for k in range(3):
                x = v[3 * k + p]
                y = v[3 * k + q]
                v[3 * k + p] = c * x - s * y
                v[3 * k + q] = s * x + c * y
    for p in range(3):  # the eigenvectors are v's columns
        for q in range(3):
            axes[3 * p + q] = v[3 * q + p]


def oriented_boxes(const double[:, ::1] sorted_points, int depth, double[:, ::1] frames, int64_t first,
                   int64_t last):
    """Leaves first..last-1: centre (3), principal axes (9, as rows), low and high extents along them (6).

    The extents are widened by a hair so rounding never makes a box exclude its own points.
    """
    cdef int64_t n = sorted_points.shape[0]
    cdef int64_t leaf, lo, hi, i
    cdef int r, c
    cdef double centre[3]
    cdef double scatter[9]
    cdef double axes[9]
    cdef double low[3]
    cdef double high[3]
    cdef double projection, widest, farthest, hair
    with nogil:
        for leaf in range(first, last):
            lo = (leaf * n) >> depth
            hi = ((leaf + 1) * n) >> depth
            for c in range(3):
                centre[c] = 0.0
            for i in range(lo, hi):
                for c in range(3):
                    centre[c] += sorted_points[i, c]
            for c in range(3):
                centre[c] /= hi - lo
            for c in range(9):
                scatter[c] = 0.0
            for i in range(lo, hi):
                for r in range(3):
                    for c in range(3):
                        scatter[3 * r + c] += (sorted_points[i, r] - centre[r]) * (sorted_points[i, c] - centre[c])
            _principal_axes(scatter, axes)
            for r in range(3):
                low[r] = INFINITY
                high[r] = -INFINITY
            for i in range(lo, hi):
                for r in range(3):
                    projection = 0.0
                    for c in range(3):
                        projection += axes[3 * r + c] * (sorted_points[i, c] - centre[c])
                    if projection < low[r]:
                        low[r] = projection
                    if projection > high[r]:
                        high[r] = projection
            widest = -INFINITY
            farthest = 0.0
            for r in range(3):
                if high[r] - low[r] > widest:
                    widest = high[r] - low[r]
                if fabs(centre[r]) > farthest:
                    farthest = fabs(centre[r])
            hair = 1e-12 * (widest + farthest)
            for c in range(3):
                frames[leaf, c] = centre[c]
                frames[leaf, 12 + c] = low[c] - hair
                frames[leaf, 15 + c] = high[c] + hair
            for c in range(9):
                frames[leaf, 3 + c] = axes[c]


# ---- search ---------------------------------------------------------------------------------------------------

cdef inline double _gap(double low, double high, double x) noexcept nogil:
    """Distance from x to the interval [low, high] (0 inside)."""
    cdef double a = low - x
    cdef double b = x - high
    cdef double g = a if a > b else b
    return g if g > 0.0 else 0.0


cdef inline double _box_distance2(const double* boxes, int64_t node, double qx, double qy, double qz) noexcept nogil:
    cdef const double* box = boxes + 6 * node
    cdef double dx = _gap(box[0], box[3], qx)
    cdef double dy = _gap(box[1], box[4], qy)
    cdef double dz = _gap(box[2], box[5], qz)
    return dx * dx + dy * dy + dz * dz


cdef inline double _oriented_distance2(const double* frames, int64_t leaf, double qx, double qy,
                                       double qz) noexcept nogil:
    cdef const double* f = frames + 18 * leaf
    cdef double dx = qx - f[0]
    cdef double dy = qy - f[1]
    cdef double dz = qz - f[2]
    cdef double total = 0.0
    cdef double p, g
    cdef int r
    for r in range(3):
        p = f[3 + 3 * r] * dx + f[4 + 3 * r] * dy + f[5 + 3 * r] * dz
        g = _gap(f[12 + r], f[15 + r], p)
        total += g * g
    return total


cdef inline bint _inside(const double* boxes, int64_t node, double qx, double qy, double qz,
                         double r) noexcept nogil:
    """Whether the ball of radius r about q lies inside the node's box (or cell)."""
    cdef const double* box = boxes + 6 * node
    return (box[0] <= qx - r and qx + r <= box[3] and box[1] <= qy - r and qy + r <= box[4]
            and box[2] <= qz - r and qz + r <= box[5])


cdef inline double _scan_nearest(const Tree* t, int64_t leaf, double qx, double qy, double qz, double* best,
                                 int64_t* found, double worst) noexcept nogil:
    """The nearest point of ``leaf`` nearer than ``worst`` (squared) into best[0] / found[0]; the new radius.
    The best so far is kept in a register and written once."""
    cdef int64_t i, row = -1
    cdef int64_t lo = (leaf * t.n) >> t.depth
    cdef int64_t hi = ((leaf + 1) * t.n) >> t.depth
    cdef const double* point = t.sorted_points + 3 * lo
    cdef double dx, dy, dz, d2
    for i in range(lo, hi):
        dx = qx - point[0]
        dy = qy - point[1]
        dz = qz - point[2]
        point += 3
        d2 = dx * dx + dy * dy + dz * dz
        row = i if d2 < worst else row  # selects, not branches: which point is nearest is a coin toss
        worst = d2 if d2 < worst else worst
    if row >= 0:
        best[0] = worst
        found[0] = row
    return worst


cdef inline double _scan_k(const Tree* t, int64_t leaf, double qx, double qy, double qz, double* best,
                           int64_t* found, int k, int least, double bound2, double worst) noexcept nogil:
    """Offer every point of ``leaf`` to the ascending k-buffer best / found; the new pruning radius (squared).
    With ``least`` 0 the buffer's free entries hold the bound, so its k-th entry is always the radius; else they
    hold inf, and a point past the bound is wanted only while fewer than ``least`` are nearer."""
    cdef double reach
    cdef int64_t i
    cdef int p
    cdef int64_t lo = (leaf * t.n) >> t.depth
    cdef int64_t hi = ((leaf + 1) * t.n) >> t.depth
    cdef const double* point = t.sorted_points + 3 * lo
    cdef double dx, dy, dz, d2
    for i in range(lo, hi):
        dx = qx - point[0]
        dy = qy - point[1]
        dz = qz - point[2]
        point += 3
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < worst:
            p = k - 1  # insert, dropping the last entry; ties keep the earlier entry first
            while p > 0 and best[p - 1] > d2:
                best[p] = best[p - 1]
                found[p] = found[p - 1]
                p -= 1
            best[p] = d2
            found[p] = i
            worst = best[k - 1]
            if least > 0:
                reach = best[least - 1] if best[least - 1] > bound2 else bound2
                worst = reach if reach < worst else worst
    return worst


cdef inline double _scan(const Tree* t, int64_t leaf, double qx, double qy, double qz, double* best, int64_t* found,
                         int k, int least, double bound2, double worst) noexcept nogil:
    if k == 1:  # a constant where _search is inlined: each query kernel keeps one of the two
        return _scan_nearest(t, leaf, qx, qy, qz, best, found, worst)
    return _scan_k(t, leaf, qx, qy, qz, best, found, k, least, bound2, worst)


cdef inline void _search(const Tree* t, double qx, double qy, double qz, double bound2, int64_t start, double* best,
                  int64_t* found, int k, int least, int64_t* stack, double* stack_bound) noexcept nogil:
    """The k nearest sorted rows within ``bound2`` of one query into best / found (squared distances, ascending;
    ``bound2`` / -1 where fewer were found), and with ``least`` > 0 the nearest ``least`` however far (the free
    entries then hold inf). Starts at leaf ``start`` (-1: the leaf cell the query is in), then climbs; see
    warm_kdtree.py."""
    cdef int64_t internal = t.internal
    cdef int64_t node, leaf, sub, left, near, far
    cdef double worst, d_left, d_right, d_near, d_far, coordinate
    cdef double free_entry = INFINITY if least > 0 else bound2
    cdef int top, i, dim
    for i in range(k):
        best[i] = free_entry
        found[i] = -1
    if start >= 0:
        leaf = start
    else:
        node = 0
        while node < internal:
            dim = <int>t.split_dim[node]
            coordinate = qx if dim == 0 else (qy if dim == 1 else qz)
            node = 2 * node + (1 if coordinate < t.split_value[node] else 2)
        leaf = node - internal
    worst = _scan(t, leaf, qx, qy, qz, best, found, k, least, bound2, free_entry)
    node = internal + leaf
    while node > 0 and not _inside(t.cells, node, qx, qy, qz, sqrt(worst) * (1.0 + 1e-12)):
        stack[0] = node + 1 if node & 1 else node - 1  # the sibling
        stack_bound[0] = _box_distance2(t.boxes, stack[0], qx, qy, qz)
        top = 1
        while top > 0:
            top -= 1
            sub = stack[top]
            if stack_bound[top] >= worst:  # the radius may have shrunk since the node was put aside
                continue
            while sub < internal:  # down the nearer child; the other waits on the stack if in reach
                left = 2 * sub + 1
                d_left = _box_distance2(t.boxes, left, qx, qy, qz)
                d_right = _box_distance2(t.boxes, left + 1, qx, qy, qz)
                near = left
                far = left + 1
                d_near = d_left
                d_far = d_right
                if d_right < d_left:
                    near = left + 1
                    far = left
                    d_near = d_right
                    d_far = d_left
                if d_far < worst:
                    stack[top] = far
                    stack_bound[top] = d_far
                    top += 1
                if d_near >= worst:
                    sub = -1
                    break
                sub = near
            # a leaf: its oriented box, tight around a flat patch, often rules it out before its points
            if sub < 0 or _oriented_distance2(t.frames, sub - internal, qx, qy, qz) >= worst:
                continue
            worst = _scan(t, sub - internal, qx, qy, qz, best, found, k, least, bound2, worst)
        node = (node - 1) >> 1


cdef int _stacks(int depth, int64_t** stack, double** stack_bound) except -1:
    """A search's stacks of nodes put aside and their distances (one entry per level, and a spare), or MemoryError;
    the caller frees both."""
    stack[0] = <int64_t*>malloc((depth + 2) * sizeof(int64_t))
    stack_bound[0] = <double*>malloc((depth + 2) * sizeof(double))
    if stack[0] == NULL or stack_bound[0] == NULL:
        free(stack[0])
        free(stack_bound[0])
        raise MemoryError()
    return 0


cdef class SearchTree:
    """A built tree's arrays, held (and their buffers acquired) once: each query call then passes only its own."""

    cdef Tree t
    cdef object arrays  # keeps the arrays the pointers in t point into alive

    def __init__(self, const double[:, ::1] sorted_points, const int64_t[::1] order, const int64_t[::1] leaf_of,
                 const double[:, ::1] boxes, const double[:, ::1] cells, const double[:, ::1] frames,
                 const int64_t[::1] split_dim, const double[::1] split_value, int depth):
        self.arrays = (sorted_points, order, leaf_of, boxes, cells, frames, split_dim, split_value)
        self.t.sorted_points = &sorted_points[0, 0]
        self.t.order = &order[0]
        self.t.leaf_of = &leaf_of[0]
        self.t.boxes = &boxes[0, 0]
        self.t.cells = &cells[0, 0]
        self.t.frames = &frames[0, 0]
        self.t.split_dim = &split_dim[0]
        self.t.split_value = &split_value[0]
        self.t.n = sorted_points.shape[0]
        self.t.depth = depth
        self.t.internal = (<int64_t>1 << depth) - 1

    def query(self, const double[:, ::1] queries, double bound, const int64_t[::1] hint, double[::1] distances,
              int64_t[::1] indices, int64_t first, int64_t last):
        """Nearest target row of queries first..last-1 within ``bound`` (inf / -1 beyond), started at the hint's
        leaf (an empty hint: none)."""
        cdef Tree* t = &self.t
        cdef bint hinted = hint.shape[0] > 0
        # search a hair past the bound, then keep what is within it: a target exactly at the bound counts
        cdef double bound2 = nextafter(bound * bound, INFINITY)
        cdef int64_t* stack
        cdef double* stack_bound
        cdef double best
        cdef int64_t found, j, start
        cdef double distance
        _stacks(t.depth, &stack, &stack_bound)
        with nogil:
            for j in range(first, last):
                start = t.leaf_of[hint[j]] if hinted and hint[j] >= 0 else -1
                _search(t, queries[j, 0], queries[j, 1], queries[j, 2], bound2, start, &best, &found, 1, 0, stack,
                        stack_bound)
                distance = sqrt(best)
                if found >= 0 and distance <= bound:
                    distances[j] = distance
                    indices[j] = t.order[found]
                else:
                    distances[j] = INFINITY
                    indices[j] = -1
        free(stack)
        free(stack_bound)

    def query_knn(self, const double[:, ::1] queries, double bound, double[:, ::1] distances, int64_t[:, ::1] rows,
                  int64_t first, int64_t last, int least=0):
        """The k = distances.shape[1] nearest target rows of queries first..last-1 within ``bound``, nearest first
        (inf / -1 where fewer are in reach), and always the nearest ``least`` of them, however far. Each query's
        buffer is its own rows of the answer."""
        cdef Tree* t = &self.t
        cdef int k = <int>distances.shape[1]
        cdef double bound2 = nextafter(bound * bound, INFINITY)
        cdef int64_t* stack
        cdef double* stack_bound
        cdef int64_t j
        cdef int i
        cdef double distance
        cdef double* best
        cdef int64_t* found
        _stacks(t.depth, &stack, &stack_bound)
        with nogil:
            for j in range(first, last):
                best = &distances[j, 0]
                found = &rows[j, 0]
                _search(t, queries[j, 0], queries[j, 1], queries[j, 2], bound2, -1, best, found, k, least, stack,
                        stack_bound)
                for i in range(k):
                    distance = sqrt(best[i])
                    if found[i] >= 0 and (distance <= bound or i < least):
                        best[i] = distance
                        found[i] = t.order[found[i]]
                    else:
                        best[i] = INFINITY
                        found[i] = -1
        free(stack)
        free(stack_bound)
