"""The one exception type that the CLI turns into a one-line message and exit status 2."""


class UserError(Exception):
    """Bad input from the user (config, arguments, paths): reported in one line, no traceback."""


class RunFailure(Exception):
    """A run that cannot go on (non-finite loss or MI, ...): one line, status 'failed', exit 1."""
