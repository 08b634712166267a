"""Robust kernels for iteratively reweighted least squares: a pair's weight from its residual.

Each kernel turns a residual r (a distance, >= 0) and a scale k > 0 into a
weight in [0, 1], the IRLS weight w(r) = rho'(r) / r of its loss rho
(Babin, Giguere and Pomerleau 2019 compare them for ICP):

========================  ===============================  ==========================
kernel                    weight w(r)                      pairs far beyond k
========================  ===============================  ==========================
``none``                  1                                count fully (least squares)
``huber``                 1 if r <= k, else k / r          count less (linear loss)
``cauchy``                1 / (1 + (r/k)^2)                fade as 1 / r^2
``geman-mcclure``         1 / (1 + (r/k)^2)^2              fade as 1 / r^4
``tukey``                 (1 - (r/k)^2)^2 if r <= k, else 0  are rejected
========================  ===============================  ==========================
"""

from __future__ import annotations

import numpy as np

KERNELS = ("none", "huber", "cauchy", "geman-mcclure", "tukey")


def robust_weights(kernel: str, residuals: np.ndarray, scale: float) -> np.ndarray:
    """Weights in [0, 1] for ``residuals`` (>= 0, inf allowed: weight 0 except for ``none``) under ``kernel``."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown robust kernel {kernel!r}; known kernels: {', '.join(KERNELS)}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"kernel scale must be a finite number > 0, got {scale!r}")
    r = np.abs(np.asarray(residuals, dtype=np.float64))
    if kernel == "none":
        return np.ones_like(r)
    u = r / scale
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if kernel == "huber":
            weights = np.where(u <= 1.0, 1.0, 1.0 / u)
        elif kernel == "cauchy":
            weights = 1.0 / (1.0 + u * u)
        elif kernel == "geman-mcclure":
            weights = 1.0 / (1.0 + u * u) ** 2
        else:  # tukey
            weights = np.where(u <= 1.0, (1.0 - u * u) ** 2, 0.0)
    return np.where(np.isfinite(r), weights, 0.0)
