"""The default pipeline's components, by name: what ``Pipeline()``, ``regpipe run`` and ``regpipe bench`` use
when none is given (a module of its own, so the command line's help needs nothing heavier)."""

DEFAULT_SAMPLER, DEFAULT_INDEX, DEFAULT_REGISTRAR = "identity", "warm-kdtree", "icp-plane"
