"""The default pipeline's components, by name: what ``Pipeline()``, ``regpipe run`` and ``regpipe bench`` use
when none is given (a module of its own, so the command line's help needs nothing heavier)."""

# qualified: a plugin that gives one of these names too cannot take the default over
DEFAULT_SAMPLER, DEFAULT_INDEX, DEFAULT_REGISTRAR = "regpipe:identity", "regpipe:warm-kdtree", "regpipe:icp-plane"
