"""regpipe adapter for KISS-ICP: one pair registered as KISS-ICP registers a scan to its map.

The component is found by regpipe through this distribution's entry point
(group ``regpipe``); importing this package does not import kiss_icp.
"""
