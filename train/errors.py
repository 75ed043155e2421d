"""How the command lines end on bad input: one line on stderr and exit status 2."""

from __future__ import annotations

import sys
from typing import NoReturn


def fail(message: str) -> NoReturn:
    """Print ``error: message`` to stderr and exit with status 2, as argparse does."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)
