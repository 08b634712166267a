"""A plugin whose component calls sys.exit(0) when it is built."""

import sys

import regpipe


class ExitsWhenBuilt:
    """Never built: its constructor exits."""

    def __init__(self):
        sys.exit(0)

    def sample(self, cloud, rng):
        return cloud


@regpipe.hookimpl
def regpipe_components():
    return [regpipe.Component("sampler", "exits-when-built", ExitsWhenBuilt)]
