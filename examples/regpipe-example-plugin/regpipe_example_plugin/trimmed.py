"""Trimmed ICP, written on regpipe's kit, and the hook that hands it to regpipe."""

from __future__ import annotations

import attrs
import numpy as np
import regpipe
from regpipe.kit import ICPLoop, Matches, open_unit_interval


@attrs.frozen(kw_only=True)
class TrimmedICP(ICPLoop):
    """Trimmed ICP (Chetverikov et al. 2002): each iteration fits only the closest `overlap` of the source's pairs.

    Robust to partial overlap and outliers when the overlap (the fraction of
    source points that have a counterpart in the target) is roughly known.
    With ``overlap=1.0`` it keeps every pair: plain point-to-point ICP.  The
    loop, its stopping rules and the other parameters are regpipe.kit.ICPLoop's;
    fitness is the fraction of source points kept.
    """

    overlap: float = attrs.field(
        validator=open_unit_interval,
        metadata={"doc": "fraction of the source's pairs kept each iteration, the closest ones, in (0, 1]"},
    )

    def weigh(self, matches: Matches) -> np.ndarray:
        """Weight 1 for the round(overlap x N) closest pairs of the N source points, 0 for the rest."""
        found = np.flatnonzero(matches.rows >= 0)  # pairs within max_correspondence_distance, if one is set
        keep = min(len(found), round(self.overlap * len(matches.rows)))
        closest = found[np.argsort(matches.distances[found], kind="stable")[:keep]]  # stable: ties by row
        weights = np.zeros(len(matches.rows))
        weights[closest] = 1.0
        return weights


@regpipe.hookimpl
def regpipe_components():
    return [regpipe.Component("registrar", "example-trimmed-icp", TrimmedICP)]
