"""A working plugin: an every-k-th-point sampler and a component that breaks its protocol."""

import numpy as np

import regpipe


class EveryKth:
    """Keep every k-th point."""

    def __init__(self, k: int = 2):
        if k < 1:
            raise ValueError("k must be >= 1")
        self.k = k

    def sample(self, cloud, rng):
        return cloud.select(np.arange(0, len(cloud), self.k))


class NotASampler:
    """Has no sample() method: creating it must fail with a PluginError."""


class WrongOutput:
    """Returns an array instead of a PointCloud."""

    def sample(self, cloud, rng):
        return cloud.points


class Crashes:
    """Fails at run time with an error regpipe does not anticipate."""

    def sample(self, cloud, rng):
        raise ZeroDivisionError("a bug inside the plugin")


class SlowWarmUp:
    """Every 20th point, after a warm-up that takes 3 s (as a compiling component's first call would)."""

    def sample(self, cloud, rng):
        return cloud.select(np.arange(0, len(cloud), 20))

    def warm_up(self):
        import time

        time.sleep(3.0)


@regpipe.hookimpl
def regpipe_components():
    return [
        regpipe.Component("sampler", "every-kth", EveryKth),
        regpipe.Component("sampler", "not-a-sampler", NotASampler),
        regpipe.Component("sampler", "wrong-output", WrongOutput),
        regpipe.Component("sampler", "crashes", Crashes),
        regpipe.Component("sampler", "slow-warm-up", SlowWarmUp),
    ]
