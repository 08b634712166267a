"""Hook specifications: the whole contract between regpipe and its plugins.

A plugin is a module (or object) named by an entry point in the ``regpipe``
group.  It implements :func:`regpipe_components` and returns the components it
provides::

    # pyproject.toml
    [project.entry-points.regpipe]
    my-plugin = "my_package.regpipe_plugin"

    # my_package/regpipe_plugin.py
    from regpipe import Component, hookimpl

    @hookimpl
    def regpipe_components():
        return [Component("sampler", "every-other", EveryOtherSampler)]
"""

from __future__ import annotations

import pluggy

PROJECT = "regpipe"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def regpipe_components():
    """Return a list of :class:`regpipe.Component` this plugin provides."""


@hookspec
def regpipe_check():
    """Optional: raise if the plugin cannot work here (say, its library fails to load).

    Lets ``regpipe_components()`` stay cheap: a plugin around a library that is
    slow to import declares its components without importing it, and does the
    import here.  regpipe calls this once, before the plugin's first component
    is built and when ``regpipe plugins`` lists plugins; an exception marks the
    plugin broken with its message.
    """
