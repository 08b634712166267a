"""regpipe's samplers as classes, for Python: ``Pipeline(sampler=Voxel(size=0.004))``.

Each is the object its spec names (``"voxel(size=0.004)"`` builds the same ``Voxel``): keyword arguments are the
spec's parameters, with their types, defaults and docs (``help(Voxel)``, ``regpipe plugins``).

=========  ============  =====================================================================
class      spec name     what it keeps
=========  ============  =====================================================================
Identity   identity      every point
Random     random        n points (or a ratio) drawn without replacement
Voxel      voxel         the centroid of each occupied voxel
Surface    surface       points drawn on a mesh's faces, by area
Lloyd      lloyd, cvt    n points spread evenly over the surface (centroidal Voronoi, Lloyd)
=========  ============  =====================================================================
"""

from regpipe.builtins.samplers.basic import IdentitySampler as Identity
from regpipe.builtins.samplers.basic import RandomSampler as Random
from regpipe.builtins.samplers.basic import VoxelSampler as Voxel
from regpipe.builtins.samplers.lloyd import LloydSampler as Lloyd
from regpipe.builtins.samplers.surface import SurfaceSampler as Surface

__all__ = ["Identity", "Lloyd", "Random", "Surface", "Voxel"]
