"""small_gicp writes its warnings straight to the process's stderr (C++ std::cerr).

regpipe promises one line on stderr per error and nothing else, so the adapter
catches what the library writes during a call and reports it in the result's
``notes`` instead, where a user (and a sweep's results.jsonl) still sees it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile


@contextlib.contextmanager
def caught_library_output():
    """Redirect file descriptor 2 for the block; yields a list that holds the captured lines afterwards."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            text = caught.read().decode("utf-8", errors="replace")
            lines.extend(line.strip() for line in text.splitlines() if line.strip())
