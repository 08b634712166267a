"""Import Open3D, making sure first that its native library can find libusb-1.0.

Open3D's shared library links ``libusb-1.0.so.0``, which minimal Linux images
do not have.  The ``libusb-package`` wheel ships that library; loading it with
RTLD_GLOBAL before importing Open3D lets the dynamic linker resolve it.  When
Open3D still cannot load, the ImportError says what is missing and how to fix it,
and regpipe lists this plugin as broken with that message.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

LIBUSB = "libusb-1.0.so.0"
_LIBUSB_FIX = (
    "install the libusb-package wheel (`pip install libusb-package`, a dependency of regpipe-open3d) "
    "or the system library (e.g. `apt-get install libusb-1.0-0`)"
)


def _preload_libusb() -> None:
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(LIBUSB, mode=ctypes.RTLD_GLOBAL)  # the system's copy, where there is one
        return
    except OSError:
        pass
    try:
        import libusb_package
    except ImportError:
        return  # Open3D's own import error below then names the missing library
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


def _load_libusb() -> None:
    """:func:`_preload_libusb`, its failure as the ImportError regpipe lists the plugin with."""
    try:
        _preload_libusb()
    except OSError as exc:
        raise ImportError(f"the libusb-1.0 library shipped by libusb-package cannot be loaded ({exc}); "
                          f"{_LIBUSB_FIX}") from exc


def _not_loadable(exc: BaseException) -> ImportError:
    """The ImportError for Open3D's native library failing to load: libusb's fix where that is what is missing."""
    message = " ".join(str(exc).split())
    if "libusb" in message:
        return ImportError(f"Open3D's native library cannot find {LIBUSB} ({message}); {_LIBUSB_FIX}")
    return ImportError(f"Open3D is installed but cannot be loaded: {type(exc).__name__}: {message}")


@functools.cache
def o3d():
    """The ``open3d`` module, imported on first use (it takes seconds), or an ImportError that says what is missing."""
    _load_libusb()
    try:
        import open3d
    except ModuleNotFoundError as exc:
        if exc.name != "open3d":
            raise ImportError(f"Open3D is installed but cannot be imported: {exc}") from exc
        raise ImportError("regpipe-open3d needs Open3D, which is not installed: `pip install open3d`") from exc
    except Exception as exc:  # a native library that does not load, a broken install
        raise _not_loadable(exc) from exc
    return open3d


def check() -> None:
    """Raise the ImportError :func:`o3d` would, without Open3D's Python start-up (0.7 s): load its native library.

    What breaks Open3D on a new machine is its native library (libusb-1.0 missing, a broken install), so loading
    that library with the dynamic linker, as its import would, tells whether the import will work in a tenth of
    the time. Where the library is not found as a file (not installed, or a stand-in package), it imports instead.
    """
    spec = importlib.util.find_spec("open3d") if "open3d" not in sys.modules else None
    folders = [] if spec is None or spec.submodule_search_locations is None else list(spec.submodule_search_locations)
    suffixes = importlib.machinery.EXTENSION_SUFFIXES
    native = [path for folder in folders for suffix in suffixes if (path := Path(folder) / f"pybind{suffix}").is_file()]
    if not native:
        o3d()
        return
    _load_libusb()
    try:
        ctypes.CDLL(str(native[0]))
    except OSError as exc:
        raise _not_loadable(exc) from exc
