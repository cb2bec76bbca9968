"""Thin Hydra entry points, one per pipeline stage (``python -m stages.<name>``).

Importing a stage (numpy, torch, Hydra) takes a second or two; a Ctrl-C in that time would
print a long ``KeyboardInterrupt`` traceback. When run as ``python -m stages.<name>``, until the
stage's ``main`` takes over (which turns Ctrl-C into one line and exit 130 itself), an interrupt
ends the process at once with one line: nothing has been written yet.
"""

import os
import signal
import sys


def _interrupted_while_starting(signum: int, frame: object) -> None:
    os.write(2, b"interrupted: nothing was written\n")
    os._exit(130)


# While `python -m` locates the module, argv[0] is "-m"; importing the package elsewhere (tests,
# notebooks) leaves Ctrl-C alone.
if sys.argv[:1] == ["-m"] and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _interrupted_while_starting)
