"""The end-of-command figure, drawn by figures/ in a child process.

The trainer never imports figures/ (matplotlib is the ``[figures]`` extra, and the figures
read saved files only): a command that ends with a figure asks ``python -m figures.draw``
for it, on the files it has just written.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path


def draw_figure(path: Path) -> str:
    """The path of the figure drawn from ``path`` (a run directory, study.json or sweep.csv).

    Or ``"skipped: <why>"``: matplotlib is not installed, or the figure command failed
    (its last line of stderr). A figure never fails the command that trained.
    """
    if importlib.util.find_spec("matplotlib") is None:
        return "skipped: No module named 'matplotlib' (the [figures] extra)"
    child = subprocess.run(
        [sys.executable, "-m", "figures.draw", str(path)], capture_output=True, text=True
    )
    lines = child.stdout.strip().splitlines()
    if child.returncode != 0 or not lines:
        why = (child.stderr.strip().splitlines() or [f"exit {child.returncode}"])[-1]
        return f"skipped: {why}"
    return lines[-1]
