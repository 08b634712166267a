"""regpipe: compose and compare point-cloud registration pipelines, built from plugins.

    >>> import regpipe
    >>> bunny = regpipe.datasets.load("stanford-bunny")
    >>> pipeline = regpipe.Pipeline(sampler="voxel(size=0.004)", index="kdtree", registrar="icp")
"""

from importlib.metadata import PackageNotFoundError, version as _version

from regpipe import runtime

runtime.configure()  # numba's pool (started at its first parallel run) and later OpenMP runtimes wait passively

# Everything else is imported when first used (PEP 562): `import regpipe` and `regpipe --help` stay fast, and a
# command pays only for the modules it needs.
_LAZY = {
    "datasets": "regpipe.datasets", "kit": "regpipe.kit",
    "PointCloud": "regpipe.cloud", "Component": "regpipe.component", "Param": "regpipe.component",
    "DatasetError": "regpipe.errors", "InputError": "regpipe.errors", "PluginError": "regpipe.errors",
    "RegpipeError": "regpipe.errors", "SpecError": "regpipe.errors", "hookimpl": "regpipe.hookspecs",
    "read_cloud": "regpipe.io", "write_cloud": "regpipe.io", "write_las": "regpipe.io", "write_pcd": "regpipe.io",
    "write_ply": "regpipe.io", "Pipeline": "regpipe.pipeline", "align": "regpipe.pipeline", "RunReport": "regpipe.pipeline",
    "Timings": "regpipe.pipeline", "BuiltIndex": "regpipe.protocols", "NeighborIndex": "regpipe.protocols",
    "Registrar": "regpipe.protocols", "Sampler": "regpipe.protocols", "Registry": "regpipe.registry",
    "default_registry": "regpipe.registry", "IterationRecord": "regpipe.result",
    "RegistrationResult": "regpipe.result", "ComponentSpec": "regpipe.spec", "parse_spec": "regpipe.spec",
    "RigidTransform": "regpipe.transform",
}


def __getattr__(name: str):
    import importlib
    import importlib.util

    module = _LAZY.get(name)
    if module is None:  # a submodule (regpipe.io, regpipe.metrics, ...), as an attribute once it is imported
        if name.startswith("_") or importlib.util.find_spec(f"regpipe.{name}") is None:
            raise AttributeError(f"module 'regpipe' has no attribute {name!r}")
        module = f"regpipe.{name}"
    loaded = importlib.import_module(module)
    value = loaded if module == f"regpipe.{name}" else getattr(loaded, name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted({*globals(), *_LAZY})


try:
    __version__ = _version("regpipe")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"


def create(kind: str, spec):
    """Build a component of ``kind`` ('sampler', 'index', 'registrar') from its spec."""
    from regpipe.registry import default_registry

    return default_registry().create(kind, spec)


__all__ = [
    "BuiltIndex", "Component", "ComponentSpec", "DatasetError", "InputError", "IterationRecord", "NeighborIndex", "Param",
    "PluginError", "PointCloud", "Pipeline", "Registrar", "RegistrationResult", "Registry", "RegpipeError",
    "RigidTransform", "RunReport", "Sampler", "SpecError", "Timings", "align", "create", "datasets", "default_registry",
    "hookimpl", "kit", "parse_spec", "read_cloud", "write_cloud", "write_las", "write_pcd", "write_ply",
]
