"""A plugin whose regpipe_components hook calls sys.exit."""

import sys

import regpipe


@regpipe.hookimpl
def regpipe_components():
    sys.exit("the hook exits on purpose")
