"""regpipe's built-in components: each module a plugin, imported by module name (see regpipe.registry).

A new built-in is a module with a ``regpipe_components`` hook, listed here.
"""

#: Plugin name -> module, in loading order.
PLUGINS = {
    "builtin-samplers": "regpipe.builtins.samplers",
    "builtin-indexes": "regpipe.builtins.indexes",
    "builtin-icp": "regpipe.builtins.icp",
    "builtin-icp-plane": "regpipe.builtins.icp_plane",
    "builtin-gicp": "regpipe.builtins.gicp",
    "builtin-lloyd": "regpipe.builtins.lloyd",
    "builtin-surface": "regpipe.builtins.surface",
    "builtin-delaunay": "regpipe.builtins.delaunay",
    "builtin-warm-kdtree": "regpipe.builtins.warm_kdtree",
    "builtin-coarse": "regpipe.builtins.coarse",
}
