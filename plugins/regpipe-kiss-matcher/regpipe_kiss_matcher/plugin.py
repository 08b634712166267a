"""The regpipe plugin of regpipe-kiss-matcher: importing it imports kiss_matcher."""

from __future__ import annotations

from regpipe import Component, hookimpl

from regpipe_kiss_matcher.registrar import KissMatcher


@hookimpl
def regpipe_components():
    return [Component("registrar", "kiss-matcher", KissMatcher)]
