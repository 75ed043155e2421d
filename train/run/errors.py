"""How the command lines end on bad input: one line on stderr and exit status 2."""

from __future__ import annotations

import contextlib
import sys
from typing import NoReturn


def fail(message: str) -> NoReturn:
    """Print ``error: message`` to stderr and exit with status 2, as argparse does."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


@contextlib.contextmanager
def file_errors_as_one_line():
    """An ``OSError`` about a file (permissions, a full disk, …) ends in :func:`fail`.

    Other errors keep their traceback: they are bugs, not bad input.
    """
    try:
        yield
    except OSError as err:
        if err.filename is None:
            raise
        fail(f"{err.filename}: {err.strerror}")
