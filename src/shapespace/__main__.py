"""``python -m shapespace`` and the ``shapespace`` command (``main``).

Importing the command line takes seconds (torch): a Ctrl-C meanwhile would end in a
KeyboardInterrupt traceback, so until ``cli.main`` runs, SIGINT ends the process with the one
line ``cli.main`` prints for it."""

import os
import signal
import sys


def _interrupted_at_start(signum, frame) -> None:
    sys.stderr.write("shapespace: interrupted\n")
    os._exit(130)  # nothing is written before the command runs: no cleanup to do


signal.signal(signal.SIGINT, _interrupted_at_start)

from shapespace.cli import main as cli_main  # noqa: E402  (after the handler: this import is the slow part)


def main() -> int:
    signal.signal(signal.SIGINT, signal.default_int_handler)  # from here cli.main says "interrupted"
    return cli_main()


if __name__ == "__main__":
    raise SystemExit(main())
