"""Sorted k-buffers for compiled k-nearest-neighbour searches (numba), as regpipe's own indexes keep them."""

from __future__ import annotations

from numba import njit


@njit(inline="always")
def offer(best, found, d2, row) -> None:
    """Put (d2, row) into the ascending buffer ``best`` / ``found`` (squared distances, rows), dropping its last
    entry; the caller has checked that d2 < best[-1].  Ties keep the earlier entry first."""
    p = best.shape[0] - 1
    while p > 0 and best[p - 1] > d2:
        best[p] = best[p - 1]
        found[p] = found[p - 1]
        p -= 1
    best[p] = d2
    found[p] = row
