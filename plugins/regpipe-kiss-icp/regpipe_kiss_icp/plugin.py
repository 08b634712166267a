"""The regpipe plugin of regpipe-kiss-icp: importing it imports kiss_icp."""

from __future__ import annotations

from regpipe import Component, hookimpl

from regpipe_kiss_icp.registrar import KissICP


@hookimpl
def regpipe_components():
    return [Component("registrar", "kiss-icp", KissICP)]
