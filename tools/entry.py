"""The `cascade` command's entry point (and `python -m tools` / `python -m tools.cli`).

Before a verb runs, `cascade` imports its command line, and through the error vocabulary numpy and
scipy: up to a second. A Ctrl-C then met Python's default handler and printed a traceback (and the
process ended killed by SIGINT). Here it is one line and exit 130, as a Ctrl-C is anywhere else:
nothing has started, so nothing is half-written. tools.cli's own handling takes over in `main`.
"""

import os
import signal


def _interrupted_while_starting(signum, frame) -> None:
    os.write(2, b"interrupted\n")
    os._exit(130)


def main() -> int:
    previous = signal.signal(signal.SIGINT, _interrupted_while_starting)
    from tools.cli import main as run_command     # the slow import

    signal.signal(signal.SIGINT, previous)
    return run_command()
