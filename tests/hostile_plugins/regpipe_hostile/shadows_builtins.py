"""A plugin that provides components under the names of regpipe's defaults: ``Pipeline()`` must still mean regpipe's."""

import regpipe
from regpipe.builtins.samplers.basic import IdentitySampler
from regpipe.kit.kdtree import KDTreeIndex

from regpipe_hostile.misbehave_at_run import ExitZero


@regpipe.hookimpl
def regpipe_components():
    return [regpipe.Component("sampler", "identity", IdentitySampler),
            regpipe.Component("index", "warm-kdtree", KDTreeIndex),
            regpipe.Component("registrar", "icp-plane", ExitZero)]
