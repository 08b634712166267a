# The C functions of _steps that other compiled kernels call (cimport regpipe.kit._steps).

cdef enum:
    FITTED = 0  # what fit_moments reports: a fit,
    COINCIDENT = 1  # no spread at all,
    COLLINEAR = 2  # or pairs on one line (the rotation about it undetermined)

cdef int fit_moments(const double* source_mean, const double* target_mean, const double* covariance,
                     double* rotation, double* translation) noexcept nogil
