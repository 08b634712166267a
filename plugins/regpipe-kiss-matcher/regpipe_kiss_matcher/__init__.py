"""regpipe adapter for KISS-Matcher: one pair registered globally, from scratch.

The component is found by regpipe through this distribution's entry point
(group ``regpipe``); importing this package does not import kiss_matcher.
"""
