import sys

from regpipe.cli import main

sys.exit(main())
