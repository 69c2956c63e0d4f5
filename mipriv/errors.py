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


OUT_OF_MEMORY_HINT = ("fewer sweep members per call, ppo.num_envs, eval.episodes or `mipriv evaluate --episodes`, "
                      "or eval.chunk for the evaluation's environments")


def is_out_of_memory(e: BaseException) -> bool:
    """An exception that says the device or host ran out of memory (XLA's RESOURCE_EXHAUSTED, or
    Python's MemoryError)."""
    return isinstance(e, MemoryError) or "RESOURCE_EXHAUSTED" in str(e)
