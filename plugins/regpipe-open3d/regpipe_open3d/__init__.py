"""regpipe adapters for Open3D: registrars, samplers and a KD-tree index.

The components are found by regpipe through this distribution's entry point
(group ``regpipe``); importing this package does not import Open3D.
"""
