"""The errors regpipe raises on purpose.

Every error a user can cause derives from :class:`RegpipeError`; the CLI turns
these into one line on stderr and exit status 2.  Anything else that escapes is
a bug in regpipe or a plugin and exits with status 1.
"""

from __future__ import annotations


class RegpipeError(Exception):
    """Root of every error regpipe raises on purpose."""


class InputError(RegpipeError, ValueError):
    """Bad data: a cloud, transform or file that is not what it must be."""


class SpecError(RegpipeError, ValueError):
    """A component spec or parameter that cannot be resolved."""


class PluginError(RegpipeError):
    """A plugin that failed to load, register or behave as its protocol says."""


class DatasetError(RegpipeError):
    """A dataset that is unknown, unavailable or failed its checksum."""


def one_line(exc: BaseException, *, with_type: bool = False) -> str:
    """The exception's message on one line (whitespace collapsed), optionally after its type name."""
    text = " ".join(str(exc).split())
    if with_type:
        return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text or type(exc).__name__


def reason(exc: BaseException) -> str:
    """What went wrong, on one line, for "cannot read (...)": the message, behind its type where the message alone
    says little (a ``KeyError(11)`` reads ``KeyError: 11``, not ``11``)."""
    text = one_line(exc)
    return text if len(text) > 3 and not text.strip("'\"").isdigit() else one_line(exc, with_type=True)
