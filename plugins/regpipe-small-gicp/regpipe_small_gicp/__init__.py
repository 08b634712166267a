"""regpipe adapters for small_gicp: registrars, a voxel sampler and a KD-tree index.

The components are found by regpipe through this distribution's entry point
(group ``regpipe``); importing this package does not import small_gicp.
"""
