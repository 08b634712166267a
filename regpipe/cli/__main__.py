"""``python -m regpipe.cli``: the ``regpipe`` command."""

import sys

from regpipe.cli import console

sys.exit(console())
