"""Run directories: atomic writes, the manifest, metrics, checkpoints and final parameters.

A run directory holds:

* ``manifest.json``: the full ``DQNConfig``, seeds, jax/jaxlib/flax/optax versions,
  backend, device kind, git revision, and progress (episodes done).
* ``metrics.npz``: per-episode metrics, every array ``[num_seeds, episodes_done, ...]``:
  ``episode_reward [A]`` (each agent's cumulative reward), ``team_reward``,
  ``stream_reward [G, W]`` (Figure 1's breakdown per (user, pilot)), ``epsilon``,
  ``loss [A]`` (mean TD loss), ``final_uav_xy_m [A, 2]``.
* ``checkpoint.npz``: the whole training carry after the last finished chunk.
* ``params.msgpack``: the final online Q-network parameters of every agent and
  seed (``flax.serialization``; leaves ``[num_seeds, num_agents, ...]``).

Every file is written to a temporary name in the same directory, fsynced, then
renamed over the old one, so a kill at any moment leaves the previous
complete version.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import flax
import jax
import jaxlib
import numpy as np
import optax


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def create_run_dir(path: Path, overwrite: bool) -> Path:
    """Create ``path``; refuse an existing non-empty directory unless ``overwrite``."""
    path = Path(path)
    if path.exists() and any(path.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"run directory {path} already exists; pass --overwrite to replace it "
                "or --resume to continue it"
            )
        for child in path.iterdir():
            if child.is_file():
                child.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path


def git_revision() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def environment_manifest() -> dict:
    device = jax.devices()[0]
    return {
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "backend": jax.default_backend(),
        "device_kind": device.device_kind,
        "num_devices": jax.device_count(),
        "git_revision": git_revision(),
    }


def tree_to_arrays(tree) -> dict[str, np.ndarray]:
    """Flatten a pytree to ``{"leaf_00000": array, ...}`` in treedef order."""
    return {f"leaf_{i:05d}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(tree))}


def arrays_to_tree(template, arrays: dict[str, np.ndarray]):
    """Inverse of :func:`tree_to_arrays` given a template with the same structure."""
    leaves, treedef = jax.tree.flatten(template)
    if len(arrays) != len(leaves):
        raise ValueError(
            f"checkpoint has {len(arrays)} leaves, the run expects {len(leaves)}: "
            "was it written by another configuration?"
        )
    restored = []
    for i, leaf in enumerate(leaves):
        value = arrays[f"leaf_{i:05d}"]
        if value.shape != leaf.shape or value.dtype != leaf.dtype:
            raise ValueError(
                f"checkpoint leaf {i} is {value.dtype}{list(value.shape)}, "
                f"expected {leaf.dtype}{list(leaf.shape)}"
            )
        restored.append(jax.numpy.asarray(value))
    return jax.tree.unflatten(treedef, restored)
