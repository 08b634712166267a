"""regpipe's registrars as classes, for Python: ``Pipeline(registrar=ICPPlane(max_iterations=50))``.

Each is the object its spec names (``"icp-plane(max_iterations=50)"`` builds the same ``ICPPlane``); keyword
arguments are the spec's parameters (``help(ICPPlane)``, ``regpipe plugins``).  The coarse stages are registrars
too, given as ``coarse=``: they need no start near the answer.

==========  ===========  ===================================================================================
class       spec name    what it minimises
==========  ===========  ===================================================================================
ICPPlane    icp-plane    point-to-plane distances (the default fine registrar)
ICP         icp          point-to-point distances (Besl & McKay)
GICP        gicp         plane-to-plane (generalized ICP, Segal et al.)
FPFHRansac  fpfh-ransac  coarse: RANSAC over FPFH feature matches
FPFHGNC     fpfh-gnc     coarse: graduated non-convexity (truncated least squares) over FPFH matches
==========  ===========  ===================================================================================
"""

from regpipe.builtins.coarse.gnc import FPFHGNC
from regpipe.builtins.coarse.ransac import FPFHRansac
from regpipe.builtins.registrars.gicp import GeneralizedICP as GICP
from regpipe.builtins.registrars.icp import PointToPointICP as ICP
from regpipe.builtins.registrars.icp_plane import PointToPlaneICP as ICPPlane

__all__ = ["FPFHGNC", "FPFHRansac", "GICP", "ICP", "ICPPlane"]
