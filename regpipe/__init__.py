"""regpipe: compose and compare point-cloud registration pipelines, built from plugins.

    >>> import regpipe
    >>> bunny = regpipe.datasets.load("stanford-bunny")
    >>> pipeline = regpipe.Pipeline(sampler="voxel(size=0.004)", index="kdtree", registrar="icp")
"""

from importlib.metadata import PackageNotFoundError, version as _version

from regpipe import runtime

runtime.configure()  # numba's pool (started at its first parallel run) and later OpenMP runtimes wait passively

from regpipe import datasets, kit  # noqa: E402
from regpipe.cloud import PointCloud
from regpipe.component import Component, Param
from regpipe.errors import DatasetError, InputError, PluginError, RegpipeError, SpecError
from regpipe.hookspecs import hookimpl
from regpipe.io import read_cloud, write_cloud, write_las, write_pcd, write_ply
from regpipe.pipeline import Pipeline, RunReport, Timings
from regpipe.protocols import BuiltIndex, NeighborIndex, Registrar, Sampler
from regpipe.registry import Registry, default_registry
from regpipe.result import IterationRecord, RegistrationResult
from regpipe.spec import ComponentSpec, parse_spec
from regpipe.transform import RigidTransform

try:
    __version__ = _version("regpipe")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"


def create(kind: str, spec):
    """Build a component of ``kind`` ('sampler', 'index', 'registrar') from its spec."""
    return default_registry().create(kind, spec)


__all__ = [
    "BuiltIndex", "Component", "ComponentSpec", "DatasetError", "InputError", "IterationRecord", "NeighborIndex", "Param",
    "PluginError", "PointCloud", "Pipeline", "Registrar", "RegistrationResult", "Registry", "RegpipeError",
    "RigidTransform", "RunReport", "Sampler", "SpecError", "Timings", "create", "datasets", "default_registry",
    "hookimpl", "kit", "parse_spec", "read_cloud", "write_cloud", "write_las", "write_pcd", "write_ply",
]
