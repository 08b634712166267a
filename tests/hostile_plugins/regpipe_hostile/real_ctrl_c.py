"""A plugin during whose import a real SIGINT arrives, as when the user presses Ctrl-C: that must stop the command."""

import os
import signal
import time

os.kill(os.getpid(), signal.SIGINT)
time.sleep(5)  # the handler runs at the next bytecode boundary, well before this ends
