"""Test-only regpipe plugins that misbehave on purpose.

Not installed: ``tests/hostile_plugins`` holds the package and its
``regpipe_hostile-0.1.dist-info`` (metadata and entry points), so putting that
folder on ``PYTHONPATH`` (or ``sys.path``) makes the entry points visible, e.g.
``PYTHONPATH=tests/hostile_plugins regpipe plugins --json``.
"""
