# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""The ICP loop's arithmetic on 3 x 3 and 6 x 6 matrices, once per iteration; compiled when regpipe is installed.

``linear_step`` solves a Gauss-Newton step's 6 x 6 normal equations (regpipe.kit.alignment.solve_linearised),
``fit_moments`` is the closed-form (Kabsch) fit from paired points' moments (regpipe.kit.alignment.fit_from_moments,
and fpfh-ransac's kernel through _steps.pxd), ``advance`` composes the pose with a step and measures the step
(regpipe.kit.icp).  A dozen numpy calls on
matrices this small cost ten times the arithmetic, and numba kernels would be compiled on a first run (seconds);
these are C, built by ``pip install``, in plain loops on stack arrays.
"""

from libc.math cimport INFINITY, cos, fabs, isfinite, sin, sqrt

import numpy as np

STEP_OK = 0  # a step
STEP_NO_EXTENT = 1  # no numbers, or nothing pinned at all: the pairs coincide
STEP_FREE_MOTION = 2  # a motion the equations leave free
STEP_SINGULAR = 3  # pinned down, yet the system itself singular (gicp's constraints differ from it)


cdef void _extremes(double* m, int n, double* low, double* high) noexcept nogil:
    """The smallest and largest eigenvalue of the symmetric n x n ``m`` (cyclic Jacobi rotations, in place).

    Jacobi's eigenvalues are accurate to rounding relative to the largest, which is what the conditioning test
    compares against."""
    cdef int sweep, p, q, k
    cdef double off, scale, apq, theta, t, c, s, mkp, mkq
    for sweep in range(60):
        off = 0.0
        scale = 0.0
        for p in range(n):
            scale += m[p * n + p] * m[p * n + p]
            for q in range(p + 1, n):
                off += m[p * n + q] * m[p * n + q]
        if off <= 1e-34 * scale or off == 0.0:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = m[p * n + q]
                if apq == 0.0:
                    continue
                theta = (m[q * n + q] - m[p * n + p]) / (2.0 * apq)
                t = 1.0 / (fabs(theta) + sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / sqrt(t * t + 1.0)
                s = t * c
                for k in range(n):  # columns p and q
                    mkp = m[k * n + p]
                    mkq = m[k * n + q]
                    m[k * n + p] = c * mkp - s * mkq
                    m[k * n + q] = s * mkp + c * mkq
                for k in range(n):  # rows p and q
                    mkp = m[p * n + k]
                    mkq = m[q * n + k]
                    m[p * n + k] = c * mkp - s * mkq
                    m[q * n + k] = s * mkp + c * mkq
    low[0] = m[0]
    high[0] = m[0]
    for p in range(1, n):
        if m[p * n + p] < low[0]:
            low[0] = m[p * n + p]
        if m[p * n + p] > high[0]:
            high[0] = m[p * n + p]


#: Relative size of the second singular value of the cross-covariance below which the pairs are treated as
#: collinear (the rotation about the line undetermined).
cdef double _COLLINEAR_TOL = 1e-10
COLLINEAR_TOL = _COLLINEAR_TOL
FIT_STATUS = (FITTED, COINCIDENT, COLLINEAR)  # fit_moments' answers (declared in _steps.pxd)


cdef void _svd3(const double* a, double* u, double* s, double* vt) noexcept nogil:
    """(u, s, vt) of the row-major 3 x 3 ``a``, singular values descending, as numpy's ``svd``; by one-sided Jacobi.

    The columns of ``a V`` are rotated pairwise until they are orthogonal (Hestenes' method): their lengths are
    the singular values, to the relative precision LAPACK's are, and ``a`` = U S V^T.  Where a singular value is
    0 the matching column of ``u`` completes an orthonormal basis."""
    cdef double w[9]
    cdef double v[9]
    cdef double norms[3]
    cdef double e[3]
    cdef int order[3]
    cdef double largest = 0.0, scale, alpha, beta, gamma, zeta, t, c, sn, wp, wq, vp, vq, tiny, dot, size
    cdef int i, k, p, q, pair, sweep, j, swap, filled, axis
    cdef bint rotated
    for i in range(9):  # scaled to entries of at most 1: squares neither underflow nor overflow
        if fabs(a[i]) > largest:
            largest = fabs(a[i])
    scale = largest if largest > 0.0 and isfinite(largest) else 1.0
    for i in range(9):
        w[i] = a[i] / scale
        v[i] = 1.0 if i % 4 == 0 else 0.0
    for sweep in range(60):
        rotated = False
        for pair in range(3):
            p = 0 if pair < 2 else 1
            q = 1 if pair == 0 else 2
            alpha = w[p] * w[p] + w[3 + p] * w[3 + p] + w[6 + p] * w[6 + p]
            beta = w[q] * w[q] + w[3 + q] * w[3 + q] + w[6 + q] * w[6 + q]
            gamma = w[p] * w[q] + w[3 + p] * w[3 + q] + w[6 + p] * w[6 + q]
            if gamma == 0.0 or fabs(gamma) <= 1e-16 * sqrt(alpha * beta):
                continue
            rotated = True
            zeta = (beta - alpha) / (2.0 * gamma)
            t = (1.0 if zeta >= 0.0 else -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta))
            c = 1.0 / sqrt(1.0 + t * t)
            sn = c * t
            for k in range(3):
                wp, wq = w[3 * k + p], w[3 * k + q]
                w[3 * k + p], w[3 * k + q] = c * wp - sn * wq, sn * wp + c * wq
                vp, vq = v[3 * k + p], v[3 * k + q]
                v[3 * k + p], v[3 * k + q] = c * vp - sn * vq, sn * vp + c * vq
        if not rotated:
            break
    for k in range(3):
        norms[k] = sqrt(w[k] * w[k] + w[3 + k] * w[3 + k] + w[6 + k] * w[6 + k])
        order[k] = k
    for i in range(1, 3):  # columns by descending length (three elements: insertion)
        j = i
        while j > 0 and norms[order[j]] > norms[order[j - 1]]:
            swap = order[j]
            order[j] = order[j - 1]
            order[j - 1] = swap
            j -= 1
    for i in range(9):
        u[i] = 0.0
    for i in range(3):
        s[i] = norms[order[i]]
        for k in range(3):
            vt[3 * i + k] = v[3 * k + order[i]]
    tiny = 1e-300 + 1e-15 * s[0]  # columns this short carry no direction: u's column is completed instead
    filled = 0
    for i in range(3):
        if s[i] > tiny:
            for k in range(3):
                u[3 * k + i] = w[3 * k + order[i]] / s[i]
            filled += 1
    for i in range(3):
        s[i] *= scale
    if filled == 0:
        u[0] = 1.0
        filled = 1
    if filled == 1:  # any unit vector perpendicular to the first column: the axis least along it, made orthogonal
        axis = 0
        for k in range(1, 3):
            if fabs(u[3 * k]) < fabs(u[3 * axis]):
                axis = k
        for k in range(3):
            e[k] = 1.0 if k == axis else 0.0
        dot = u[3 * axis]
        size = 0.0
        for k in range(3):
            e[k] -= dot * u[3 * k]
            size += e[k] * e[k]
        for k in range(3):
            u[3 * k + 1] = e[k] / sqrt(size)
        filled = 2
    if filled == 2:  # the cross product of the first two columns
        u[2] = u[3] * u[7] - u[6] * u[4]
        u[5] = u[6] * u[1] - u[0] * u[7]
        u[8] = u[0] * u[4] - u[3] * u[1]


def svd3(const double[:, ::1] a):
    """(u, s, vt) of a 3 x 3 matrix, singular values descending, as numpy's ``svd`` (one-sided Jacobi)."""
    cdef double m[9]
    if a.shape[0] != 3 or a.shape[1] != 3:
        raise ValueError("svd3 takes a 3 x 3 matrix")
    _copy3(a, m)
    u = np.empty((3, 3))
    s = np.empty(3)
    vt = np.empty((3, 3))
    cdef double[:, ::1] out_u = u
    cdef double[::1] out_s = s
    cdef double[:, ::1] out_vt = vt
    _svd3(m, &out_u[0, 0], &out_s[0], &out_vt[0, 0])
    return u, s, vt


cdef int fit_moments(const double* source_mean, const double* target_mean, const double* covariance,
                     double* rotation, double* translation) noexcept nogil:
    """R, t (row-major) of the least-squares rigid fit of pairs with these means and cross-covariance
    sum (s_i - s_mean)(t_i - t_mean)^T: FITTED, or COINCIDENT / COLLINEAR with R, t the identity and zero."""
    cdef double u[9]
    cdef double s[3]
    cdef double vt[9]
    cdef double det
    cdef int r, c, k, flip
    _svd3(covariance, u, s, vt)
    for k in range(9):
        rotation[k] = 1.0 if k % 4 == 0 else 0.0
    for k in range(3):
        translation[k] = 0.0
    if not (isfinite(s[0]) and s[0] > 0.0):
        return COINCIDENT
    if s[1] <= _COLLINEAR_TOL * s[0]:
        return COLLINEAR
    for flip in range(2):  # R = V U^T; if that is the reflection, turn about the least determined axis instead
        for r in range(3):
            for c in range(3):
                rotation[3 * r + c] = vt[r] * u[3 * c] + vt[3 + r] * u[3 * c + 1] + vt[6 + r] * u[3 * c + 2]
        det = (rotation[0] * (rotation[4] * rotation[8] - rotation[5] * rotation[7])
               - rotation[1] * (rotation[3] * rotation[8] - rotation[5] * rotation[6])
               + rotation[2] * (rotation[3] * rotation[7] - rotation[4] * rotation[6]))
        if det >= 0 or flip == 1:
            break
        for k in range(3):
            vt[6 + k] = -vt[6 + k]
    for r in range(3):
        translation[r] = target_mean[r] - (rotation[3 * r] * source_mean[0] + rotation[3 * r + 1] * source_mean[1]
                                           + rotation[3 * r + 2] * source_mean[2])
    return FITTED


def fit(const double[::1] source_mean, const double[::1] target_mean, const double[:, ::1] covariance):
    """(FITTED / COINCIDENT / COLLINEAR, R, t) of the closed-form fit from paired points' moments."""
    cdef double h[9]
    cdef double ms[3]
    cdef double mt[3]
    cdef int i, failure
    if source_mean.shape[0] != 3 or target_mean.shape[0] != 3 or covariance.shape[0] != 3 \
            or covariance.shape[1] != 3:
        raise ValueError("fit takes two means of 3 and a 3 x 3 cross-covariance")
    _copy3(covariance, h)
    for i in range(3):
        ms[i] = source_mean[i]
        mt[i] = target_mean[i]
    rotation = np.empty((3, 3))
    translation = np.empty(3)
    cdef double[:, ::1] out_r = rotation
    cdef double[::1] out_t = translation
    failure = fit_moments(ms, mt, h, &out_r[0, 0], &out_t[0])
    return failure, rotation, translation


cdef double _balance(const double[:, ::1] system) noexcept nogil:
    """sqrt(trace of the translation block / trace of the rotation block) of a 6 x 6 (rotation, translation)
    system; 1 where either is not positive (regpipe.kit.alignment.balanced)."""
    cdef double rotation = system[0, 0] + system[1, 1] + system[2, 2]
    cdef double translation = system[3, 3] + system[4, 4] + system[5, 5]
    return sqrt(translation / rotation) if rotation > 0.0 and translation > 0.0 else 1.0


def balance(const double[:, ::1] system) -> float:
    """The rotation block's scale that makes both blocks of a 6 x 6 (rotation, translation) system weigh alike."""
    return _balance(system)


cdef void _rodrigues(double x, double y, double z, double* r) noexcept nogil:
    """r (3 x 3, row-major) = the rotation by |v| radians about v = (x, y, z)."""
    cdef double angle = sqrt(x * x + y * y + z * z)
    cdef double s, c
    cdef int i
    for i in range(9):
        r[i] = 1.0 if i % 4 == 0 else 0.0
    if angle < 1e-300:
        return
    x, y, z = x / angle, y / angle, z / angle
    s = sin(angle)
    c = 1.0 - cos(angle)  # R = I + sin K + (1 - cos) K^2, K = [k]x
    r[0], r[1], r[2] = 1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y
    r[3], r[4], r[5] = c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x
    r[6], r[7], r[8] = c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)


def linear_step(const double[:, ::1] a, const double[::1] b, const double[:, ::1] pinned, const double[::1] centre,
                double tolerance):
    """(status, R, t) of the step ``a x = b`` linearised about ``centre`` (x = rotation vector, translation):
    STEP_OK, or why there is none, judged on ``pinned`` with its rotation block balanced (smallest eigenvalue at
    most ``tolerance`` times the largest: a free motion)."""
    cdef double m[36]
    cdef double x[6]
    cdef double r[9]
    cdef double low, high, f, total, scale, swap
    cdef int i, j, k, col, row, pivot
    rotation = np.eye(3)
    translation = np.zeros(3)
    cdef double[:, ::1] out_r = rotation
    cdef double[::1] out_t = translation
    if a.shape[0] != 6 or a.shape[1] != 6 or pinned.shape[0] != 6 or pinned.shape[1] != 6 or b.shape[0] != 6:
        raise ValueError("linear_step takes 6 x 6 systems and 6 right-hand sides")
    for i in range(6):
        if not isfinite(b[i]):
            return STEP_NO_EXTENT, rotation, translation
        for j in range(6):
            if not (isfinite(a[i, j]) and isfinite(pinned[i, j])):
                return STEP_NO_EXTENT, rotation, translation
    scale = _balance(pinned)
    for i in range(6):
        for j in range(6):
            m[i * 6 + j] = pinned[i, j] * (scale if i < 3 else 1.0) * (scale if j < 3 else 1.0)
    _extremes(m, 6, &low, &high)
    if not high > 0.0:
        return STEP_NO_EXTENT, rotation, translation
    if low <= tolerance * high:
        return STEP_FREE_MOTION, rotation, translation
    # a x = b by Gaussian elimination with partial pivoting (LAPACK's gesv, in plain loops)
    for i in range(6):
        x[i] = b[i]
        for j in range(6):
            m[i * 6 + j] = a[i, j]
    for col in range(6):
        pivot = col
        for row in range(col + 1, 6):
            if fabs(m[row * 6 + col]) > fabs(m[pivot * 6 + col]):
                pivot = row
        if m[pivot * 6 + col] == 0.0:
            return STEP_SINGULAR, rotation, translation
        if pivot != col:
            for k in range(6):
                swap = m[col * 6 + k]
                m[col * 6 + k] = m[pivot * 6 + k]
                m[pivot * 6 + k] = swap
            swap = x[col]
            x[col] = x[pivot]
            x[pivot] = swap
        for row in range(col + 1, 6):
            f = m[row * 6 + col] / m[col * 6 + col]
            if f != 0.0:
                for k in range(col, 6):
                    m[row * 6 + k] -= f * m[col * 6 + k]
                x[row] -= f * x[col]
    for row in range(5, -1, -1):
        total = x[row]
        for k in range(row + 1, 6):
            total -= m[row * 6 + k] * x[k]
        x[row] = total / m[row * 6 + row]
    _rodrigues(x[0], x[1], x[2], r)
    for i in range(3):  # the step about the centre, written about the origin: t = x_t + c - R c
        out_t[i] = x[3 + i] + centre[i]
        for k in range(3):
            out_r[i, k] = r[i * 3 + k]
            out_t[i] -= r[i * 3 + k] * centre[k]
    return STEP_OK, rotation, translation


cdef double _rms_motion(const double* r, const double* t, const double* mean, const double* covariance) noexcept nogil:
    """RMS of |R p + t - p| over points p with this mean and (biased) covariance (regpipe.kit.convergence's
    rms_motion): |(R - I) mean + t|^2 + trace((R - I) C (R - I)^T)."""
    cdef double squared = 0.0
    cdef double shifted
    cdef int i, c, d
    for i in range(3):
        shifted = t[i] - mean[i]
        for c in range(3):
            shifted += r[i * 3 + c] * mean[c]
        squared += shifted * shifted
        for c in range(3):
            for d in range(3):
                squared += ((r[i * 3 + c] - (1.0 if i == c else 0.0)) * covariance[c * 3 + d]
                            * (r[i * 3 + d] - (1.0 if i == d else 0.0)))
    return sqrt(squared if squared > 0.0 else 0.0)


def rms_motion(const double[:, ::1] rotation, const double[::1] translation, const double[::1] mean,
               const double[:, ::1] covariance) -> float:
    """RMS of |R p + t - p| over points p with this mean and (biased) covariance (regpipe.kit.rms_motion)."""
    cdef double r[9]
    cdef double c[9]
    cdef double t[3]
    cdef double m[3]
    cdef int i
    if translation.shape[0] != 3 or mean.shape[0] != 3 or rotation.shape[0] != 3 or rotation.shape[1] != 3 \
            or covariance.shape[0] != 3 or covariance.shape[1] != 3:
        raise ValueError("rms_motion takes a 3 x 3 rotation and covariance, a translation and a mean of 3")
    _copy3(rotation, r)
    _copy3(covariance, c)
    for i in range(3):
        t[i] = translation[i]
        m[i] = mean[i]
    return _rms_motion(r, t, m, c)


cdef void _moved_moments(const double* r, const double* t, const double* centre, const double* spread,
                         double* mean, double* moments) noexcept nogil:
    """The mean and covariance of points with ``centre`` and ``spread`` once moved by (r, t)."""
    cdef double half[9]
    cdef int i, c, k
    for i in range(3):
        mean[i] = t[i]
        for k in range(3):
            mean[i] += r[i * 3 + k] * centre[k]
        for c in range(3):
            half[i * 3 + c] = 0.0
            for k in range(3):
                half[i * 3 + c] += r[i * 3 + k] * spread[k * 3 + c]
    for i in range(3):
        for c in range(3):
            moments[i * 3 + c] = 0.0
            for k in range(3):
                moments[i * 3 + c] += half[i * 3 + k] * r[c * 3 + k]


cdef void _copy3(const double[:, ::1] m, double* out) noexcept nogil:
    cdef int i, j
    for i in range(3):
        for j in range(3):
            out[i * 3 + j] = m[i, j]


def advance(const double[:, ::1] rotation, const double[::1] translation, const double[:, ::1] step_r,
            const double[::1] step_t, const double[:, ::1] last_r, const double[::1] last_t, bint has_last,
            const double[::1] centre, const double[:, ::1] spread):
    """The pose after a step and what the stopping rules need of it (regpipe.kit.icp's loop).

    Returns (R, t and the 4 x 4 of the new pose; the step's RMS motion of the source points; their RMS
    displacement from the pose (last_r, last_t) two steps back, inf without one (``has_last`` False); the new
    rotation's max |R^T R - I|, inf when a number is not finite or the determinant is negative).  The source's
    moments (``centre``, ``spread``, in its own frame) stand in for its points.
    """
    cdef double r0[9]
    cdef double sr[9]
    cdef double nr[9]
    cdef double st[3]
    cdef double nt[3]
    cdef double mean[3]
    cdef double moments[9]
    cdef double sp[9]
    cdef double c0[3]
    cdef double rel[9]
    cdef double shift[3]
    cdef double lr[9]
    cdef double dot, gap, deviation = 0.0, motion, returned = INFINITY, det
    cdef bint finite = True
    cdef int i, j, k
    _copy3(rotation, r0)
    _copy3(step_r, sr)
    _copy3(spread, sp)
    for i in range(3):
        st[i] = step_t[i]
        c0[i] = centre[i]
    for i in range(3):  # the step after the pose
        nt[i] = st[i]
        for j in range(3):
            nr[i * 3 + j] = sr[i * 3] * r0[j] + sr[i * 3 + 1] * r0[3 + j] + sr[i * 3 + 2] * r0[6 + j]
            nt[i] += sr[i * 3 + j] * translation[j]
    new_r = np.empty((3, 3))
    new_t = np.empty(3)
    pose = np.eye(4)
    cdef double[:, ::1] out_r = new_r
    cdef double[::1] out_t = new_t
    cdef double[:, ::1] out_pose = pose
    for i in range(3):
        out_t[i] = nt[i]
        out_pose[i, 3] = nt[i]
        finite = finite and isfinite(nt[i])
        for j in range(3):
            out_r[i, j] = nr[i * 3 + j]
            out_pose[i, j] = nr[i * 3 + j]
            finite = finite and isfinite(nr[i * 3 + j])
            dot = nr[i] * nr[j] + nr[3 + i] * nr[3 + j] + nr[6 + i] * nr[6 + j]
            gap = fabs(dot - (1.0 if i == j else 0.0))
            if gap > deviation:
                deviation = gap
    det = (nr[0] * (nr[4] * nr[8] - nr[5] * nr[7]) - nr[1] * (nr[3] * nr[8] - nr[5] * nr[6])
           + nr[2] * (nr[3] * nr[7] - nr[4] * nr[6]))
    if not finite or det < 0.0:
        deviation = INFINITY
    cdef double t0[3]
    for i in range(3):
        t0[i] = translation[i]
    _moved_moments(r0, t0, c0, sp, mean, moments)
    motion = _rms_motion(sr, st, mean, moments)
    if has_last:  # from the pose two steps back to the new one: relative = new_r last_r^T
        _copy3(last_r, lr)
        for i in range(3):
            for j in range(3):
                rel[i * 3 + j] = nr[i * 3] * lr[j * 3] + nr[i * 3 + 1] * lr[j * 3 + 1] + nr[i * 3 + 2] * lr[j * 3 + 2]
        for i in range(3):
            shift[i] = nt[i]
            for k in range(3):
                shift[i] -= rel[i * 3 + k] * last_t[k]
        for i in range(3):
            t0[i] = last_t[i]
        _moved_moments(lr, t0, c0, sp, mean, moments)
        returned = _rms_motion(rel, shift, mean, moments)
    return new_r, new_t, pose, motion, returned, deviation


def symmetric_extremes(const double[:, ::1] matrix):
    """(smallest, largest) eigenvalue of a symmetric matrix of at most 6 x 6, by the conditioning test's method."""
    cdef double m[36]
    cdef double low, high
    cdef int n = matrix.shape[0], i, j
    if n > 6 or matrix.shape[1] != n or n < 1:
        raise ValueError("symmetric_extremes takes a square matrix of 1 x 1 to 6 x 6")
    for i in range(n):
        for j in range(n):
            m[i * n + j] = matrix[i, j]
    _extremes(m, n, &low, &high)
    return low, high
