"""The regpipe plugin of regpipe-kiss-icp.

Declaring the component imports nothing of kiss_icp (its configuration loads pydantic, 0.2 s); regpipe_check
loads its native bindings, before the first component is built and when `regpipe plugins` lists plugins.
"""

from __future__ import annotations

from regpipe import Component, hookimpl

from regpipe_kiss_icp.registrar import KissICP


@hookimpl
def regpipe_components():
    return [Component("registrar", "kiss-icp", KissICP)]


@hookimpl
def regpipe_check():
    import kiss_icp.pybind.kiss_icp_pybind  # noqa: F401 - the native library: raises if it cannot load
