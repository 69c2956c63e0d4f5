"""The one exception type that the CLI turns into a one-line message and exit status 2, and the
one-line warnings (``mipriv: warning: ...`` on stderr) of a run that goes on."""

import sys


class UserError(Exception):
    """Bad input from the user (config, arguments, paths): reported in one line, no traceback."""


class RunFailure(Exception):
    """A run that cannot go on (non-finite loss or MI, ...): one line, status 'failed', exit 1."""


def warn(message: str) -> None:
    """One line on stderr: ``mipriv: warning: MESSAGE``."""
    print(f"mipriv: warning: {message}", file=sys.stderr, flush=True)
