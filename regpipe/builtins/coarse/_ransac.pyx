# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""fpfh-ransac's sampling loop, in C (built by pip install): a numba kernel compiled on a first run for 8-15 s.

The random numbers come from numpy's generator, drawn by the caller (three uniform numbers in [0, 1) per
sample), so a seed means the same samples whatever the batches.
"""

from libc.math cimport ceil, log, sqrt

from regpipe.kit._steps cimport FITTED, fit_moments

ITERATION, NEEDED, BEST, HYPOTHESES = range(4)  # the state carried from one batch to the next


cdef inline double _distance(const double* rows, int p, int q) noexcept nogil:
    cdef double d0 = rows[3 * p] - rows[3 * q], d1 = rows[3 * p + 1] - rows[3 * q + 1]
    cdef double d2 = rows[3 * p + 2] - rows[3 * q + 2]
    return sqrt(d0 * d0 + d1 * d1 + d2 * d2)


cdef inline double _gap(const double* r, const double* t, const double* x, const double* y) noexcept nogil:
    """|R x + t - y|^2."""
    cdef double total = 0.0, e
    cdef int c
    for c in range(3):
        e = r[3 * c] * x[0] + r[3 * c + 1] * x[1] + r[3 * c + 2] * x[2] + t[c] - y[c]
        total += e * e
    return total


cdef Py_ssize_t _count_inliers(const double[:, ::1] src, const double[:, ::1] dst, const double* r, const double* t,
                               double squared) noexcept nogil:
    cdef Py_ssize_t i, count = 0
    for i in range(src.shape[0]):
        if _gap(r, t, &src[i, 0], &dst[i, 0]) < squared:
            count += 1
    return count


cdef inline Py_ssize_t _index(double uniform, Py_ssize_t n) noexcept nogil:
    """A row of 0 .. n-1 from a uniform number in [0, 1)."""
    cdef Py_ssize_t i = <Py_ssize_t>(uniform * n)
    return i if i < n else n - 1


def ransac(const double[:, ::1] src, const double[:, ::1] dst, double threshold, double edge_ratio,
           double confidence, const double[:, ::1] draws, long long[::1] state, double[:, ::1] best_r,
           double[::1] best_t):
    """Seeded 3-point RANSAC from the iteration ``state`` holds on, a sample per row of ``draws``, fewer once the
    confidence is reached: ``state`` (iteration, iterations needed, best inlier count, valid hypotheses) and the
    best rotation and translation are updated in place."""
    cdef Py_ssize_t n = src.shape[0], row, i0, i1, i2, low, high, count
    cdef long long iteration = state[ITERATION], needed = state[NEEDED], hypotheses = state[HYPOTHESES]
    cdef long long best = state[BEST], first = state[ITERATION], until = first + draws.shape[0]
    cdef double squared = threshold * threshold, log_miss = log(1.0 - confidence), ratio, hit, estimate
    cdef double a[9]
    cdef double b[9]
    cdef double ma[3]
    cdef double mb[3]
    cdef double h[9]
    cdef double r[9]
    cdef double t[3]
    cdef double ls, ld
    cdef Py_ssize_t idx[3]
    cdef int p, q, k, c, j
    cdef bint ok
    if n < 3 or dst.shape[0] != n or src.shape[1] != 3 or dst.shape[1] != 3 or draws.shape[1] != 3 \
            or state.shape[0] != 4 or best_r.shape[0] != 3 or best_r.shape[1] != 3 or best_t.shape[0] != 3:
        raise ValueError("ransac takes two N x 3 arrays of N >= 3 paired rows, draws of 3 a row, a state of 4")
    with nogil:
        while iteration < needed and iteration < until:
            row = iteration - first
            iteration += 1
            i0 = _index(draws[row, 0], n)  # three distinct rows
            i1 = _index(draws[row, 1], n - 1)
            if i1 >= i0:
                i1 += 1
            i2 = _index(draws[row, 2], n - 2)
            low, high = min(i0, i1), max(i0, i1)
            if i2 >= low:
                i2 += 1
            if i2 >= high:
                i2 += 1
            idx[0], idx[1], idx[2] = i0, i1, i2
            for k in range(3):
                for c in range(3):
                    a[3 * k + c] = src[idx[k], c]
                    b[3 * k + c] = dst[idx[k], c]
            ok = True
            for p in range(3):  # edge lengths agree (Open3D's CorrespondenceCheckerBasedOnEdgeLength)
                q = (p + 1) % 3
                ls = _distance(a, p, q)
                ld = _distance(b, p, q)
                if ls < edge_ratio * ld or ld < edge_ratio * ls:
                    ok = False
                    break
            if not ok:
                continue
            for c in range(3):
                ma[c] = (a[c] + a[3 + c] + a[6 + c]) / 3.0
                mb[c] = (b[c] + b[3 + c] + b[6 + c]) / 3.0
            for j in range(9):
                h[j] = 0.0
            for k in range(3):
                for p in range(3):
                    for c in range(3):
                        h[3 * p + c] += (a[3 * k + p] - ma[p]) * (b[3 * k + c] - mb[c])
            if fit_moments(ma, mb, h, r, t) != FITTED:
                continue
            for k in range(3):  # the sample itself lands within the threshold (CorrespondenceCheckerBasedOnDistance)
                if _gap(r, t, &a[3 * k], &b[3 * k]) >= squared:
                    ok = False
                    break
            if not ok:
                continue
            hypotheses += 1
            count = _count_inliers(src, dst, r, t, squared)
            if count > best:
                best = count
                for j in range(9):
                    best_r[j // 3, j % 3] = r[j]
                for c in range(3):
                    best_t[c] = t[c]
                ratio = <double>count / n
                hit = ratio * ratio * ratio
                if hit >= 1.0:
                    needed = iteration
                elif hit > 0.0:
                    estimate = log_miss / log(1.0 - hit)
                    if estimate < needed:
                        needed = max(iteration, <long long>ceil(estimate))
    state[ITERATION], state[NEEDED], state[BEST], state[HYPOTHESES] = iteration, needed, best, hypotheses
