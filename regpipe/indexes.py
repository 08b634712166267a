"""regpipe's neighbour indexes as classes, for Python: ``Pipeline(index=WarmKDTree())``.

Each is the object its spec names (``"warm-kdtree"`` builds the same ``WarmKDTree``); keyword arguments are the
spec's parameters (``help(WarmKDTree)``, ``regpipe plugins``).

===========  ============  ==============================================================================
class        spec name     search
===========  ============  ==============================================================================
WarmKDTree   warm-kdtree   a k-d tree whose queries start from the previous answers (the default; compiled)
KDTree       kdtree        scipy's cKDTree: the reference every other index is checked against
Delaunay     delaunay      a walk on the Delaunay triangulation of the target
Brute        brute         every query against every point: the baseline
===========  ============  ==============================================================================
"""

from regpipe.builtins.indexes.brute import BruteForceIndex as Brute
from regpipe.builtins.indexes.delaunay import DelaunayIndex as Delaunay
from regpipe.builtins.indexes.warm_kdtree import WarmKDTreeIndex as WarmKDTree
from regpipe.kit.kdtree import KDTreeIndex as KDTree

__all__ = ["Brute", "Delaunay", "KDTree", "WarmKDTree"]
