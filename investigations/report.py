"""A benchmark's JSON report: printed, and written atomically where ``--out`` names a file."""

from __future__ import annotations

import json
from pathlib import Path


def emit(report: dict, out: Path | None) -> dict:
    """Print ``report``; with ``out``, also write it there (a new file, whole or not at all)."""
    if out:
        from train.run.io import atomic_write_json

        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out, report)
    print(json.dumps(report, indent=2))
    return report
