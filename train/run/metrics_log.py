"""A run's per-episode metrics on disk: one file per chunk, read back as one.

Every finished chunk writes its own ``metrics.<first>.npz`` (``first``: the chunk's first
episode, nine digits), atomically, so the cost of a chunk does not grow with the run. A
finished run joins them into ``metrics.npz`` once and removes them. Every array is
``[num_seeds, episodes, ...]``; the fields are listed in :mod:`train.run.io`.

Readers join ``metrics.npz`` (when there is one: a finished run, one that was extended
afterwards, or a run written before chunk files existed, which rewrote it whole after
every chunk) with the chunk files in episode order. A file covering episodes another
already holds adds nothing: the same episodes always have the same metrics.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from train.run import io

JOINED = "metrics.npz"
CHUNK_NAME = re.compile(r"metrics\.(\d{9})\.npz")


def chunk_path(run_dir: Path, first: int) -> Path:
    """Where the chunk whose first episode is ``first`` keeps its metrics."""
    return Path(run_dir) / f"metrics.{first:09d}.npz"


def write_chunk(run_dir: Path, first: int, metrics: dict[str, np.ndarray]) -> None:
    """One chunk's metrics (``[S, chunk, ...]``, episodes ``first..``), atomically."""
    io.atomic_write_npz(chunk_path(run_dir, first), metrics)


def chunk_files(run_dir: Path) -> list[tuple[int, Path]]:
    """``(first episode, path)`` of every chunk file in ``run_dir``, in episode order."""
    found = []
    for path in Path(run_dir).iterdir():
        match = CHUNK_NAME.fullmatch(path.name)
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def join_into_one(run_dir: Path, metrics: dict[str, np.ndarray]) -> None:
    """Write ``metrics`` (the whole run) as ``metrics.npz``, then remove the chunk files.

    A kill between the two leaves chunk files that ``metrics.npz`` already covers, which
    :func:`load` skips.
    """
    io.atomic_write_npz(Path(run_dir) / JOINED, metrics)
    for _, path in chunk_files(run_dir):
        path.unlink()


def _pieces(run_dir: Path) -> list[tuple[int, Path]]:
    joined = Path(run_dir) / JOINED
    return ([(0, joined)] if joined.exists() else []) + chunk_files(run_dir)


def _read(path: Path, first: int) -> dict[str, np.ndarray]:
    try:
        return io.load_npz(path)
    except io.RunFileError as err:
        raise io.RunFileError(
            f"{err}: the per-episode metrics it holds (from episode {first}) are lost (the "
            f"checkpoint holds the training state, not them). To go on without them, move "
            f"{path.name} out of the run directory: those episodes then read as NaN"
        ) from None


def nan_like(template: dict[str, np.ndarray], episodes: int) -> dict[str, np.ndarray]:
    """NaN metrics of ``episodes`` episodes, shaped like ``template`` (every field is float)."""
    return {
        k: np.full(v.shape[:1] + (episodes,) + v.shape[2:], np.nan, v.dtype)
        for k, v in template.items()
    }


def load(
    run_dir: Path, done: int | None = None, on_gap: Callable[[int, int], None] | None = None
) -> dict[str, np.ndarray] | None:
    """The run's metrics of episodes ``0..done-1`` (``None``: all the files hold).

    Episodes no file holds (a file moved away) read as NaN, and ``on_gap(first, last)``
    hears of each such span. ``None`` if the directory holds no metrics at all;
    :class:`train.run.io.RunFileError` naming the file and its episodes if one is damaged.
    """
    parts, end = [], 0
    for first, path in _pieces(run_dir):
        arrays = _read(path, first)
        length = next(iter(arrays.values())).shape[1]
        if first + length <= end:
            continue
        if first > end:
            parts.append(nan_like(arrays, first - end))
            if on_gap is not None:
                on_gap(end, first - 1)
        parts.append({k: v[:, max(end - first, 0) :] for k, v in arrays.items()})
        end = first + length
    if not parts:
        return None
    if done is not None and end < done:
        parts.append(nan_like(parts[-1], done - end))
        if on_gap is not None:
            on_gap(end, done - 1)
    joined = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[-1]}
    return joined if done is None else {k: v[:, :done] for k, v in joined.items()}


def read(run_dir: Path) -> dict[str, np.ndarray]:
    """All the metrics the run's files hold; :class:`train.run.io.RunFileError` if none."""
    metrics = load(run_dir)
    if metrics is None:
        raise io.RunFileError(
            f"{run_dir} holds no metrics: neither {JOINED} nor a chunk's metrics.<episode>.npz"
        )
    return metrics
