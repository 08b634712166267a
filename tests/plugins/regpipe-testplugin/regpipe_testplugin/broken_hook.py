"""A plugin whose hook raises."""

import regpipe


@regpipe.hookimpl
def regpipe_components():
    raise RuntimeError("this plugin's hook is broken on purpose")
