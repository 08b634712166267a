import sys

from regpipe.cli import console

sys.exit(console())
