"""The console entry point (`dfdcal`, `python -m dfdcal`): Ctrl-C at any moment, even while
the command line's modules are still being imported, gives one line and exit code 130.

This module imports nothing but the standard library before it guards the import of
:mod:`dfdcal.cli`, which is why it is separate from it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys

#: The exit code of a process ended by SIGINT in every POSIX shell (128 + 2).
EXIT_INTERRUPTED = 128 + signal.SIGINT


def main(argv=None):
    """Run the CLI; on Ctrl-C print ``dfdcal: interrupted`` and exit with 130. Temporary
    files are removed on the way out (dfdcal.io.atomic), or by the next run if the process
    is killed."""
    try:
        from dfdcal.cli import main as cli_main

        cli_main(argv)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C adds no traceback
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.write(2, b"dfdcal: interrupted\n")
        # Not sys.exit: CPython (3.11) re-kills itself with SIGINT at exit when the interrupt
        # landed in some C-level code runs during imports, even though it was handled here.
        # Files were closed and temporaries removed on the way up (``with`` blocks).
        os._exit(EXIT_INTERRUPTED)


if __name__ == "__main__":  # pragma: no cover
    main()
