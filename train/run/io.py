"""Run directories: atomic writes, the manifest, metrics, checkpoints and final parameters.

A run directory holds:

* ``manifest.json``: the full ``DQNConfig``, seeds, jax/jaxlib/flax/optax versions,
  backend, device kind, git revision and whether the tree was dirty, and progress
  (episodes done).
* ``metrics.<first>.npz`` per finished chunk while the run goes on, joined into
  ``metrics.npz`` when it finishes (:mod:`train.run.metrics_log`): per-episode metrics, every
  array ``[num_seeds, episodes, ...]``: ``episode_reward [A]`` (each agent's cumulative
  reward), ``team_reward``, ``stream_reward [G, W]`` (Figure 1's breakdown per (user,
  pilot)), ``epsilon``, ``loss [A]`` (mean TD loss), ``final_uav_xy_m [A, 2]``.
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
import re
import subprocess
import tempfile
import zipfile
from pathlib import Path

import flax
import jax
import jaxlib
import numpy as np
import optax

from train.optim.lazy_adam import DrawnRows, drawn_from_moments


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: Path, write) -> None:
    """Call ``write(f)`` on a temporary file, fsync it and rename it over ``path``.

    The file gets the mode an ordinary ``open`` would give it (0666 less the umask), not
    the 0600 of a temporary file, so colleagues on a shared filesystem can read a run.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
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


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda f: f.write(data))


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` to ``path`` atomically, straight into the file (a checkpoint of two
    paper seeds is 62 MB; a copy in memory first touched twice that again)."""
    atomic_write(path, lambda f: np.savez(f, **arrays))


class RunFileError(ValueError):
    """A run file that is missing, damaged or of another format; the message says which."""


def load_npz(path: Path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.exists():
        raise RunFileError(f"{path} does not exist")
    try:
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise RunFileError(f"{path} is damaged ({type(err).__name__}: {err})") from None


def load_json(path: Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise RunFileError(f"{path} does not exist: is {path.parent} a run directory?")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RunFileError(f"{path} is damaged ({type(err).__name__}: {err})") from None


def load_manifest(run_dir: Path) -> dict:
    """A run's ``manifest.json``, checked for the fields every run has.

    :class:`RunFileError` says whether the directory, the file or a field is wrong.
    """
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise RunFileError(f"run directory {run_dir} does not exist")
    if not run_dir.is_dir():
        raise RunFileError(f"{run_dir} is a file, not a run directory")
    path = run_dir / "manifest.json"
    try:
        manifest = load_json(path)
    except RunFileError as err:
        if not path.exists():
            raise
        raise RunFileError(
            f"{err}: it holds the run's config, so the run cannot be resumed; its other "
            "files are intact (train the same config into another --name to start over)"
        ) from None
    if not isinstance(manifest, dict):
        raise RunFileError(f"{path} does not hold a jaxuav run (not a JSON object)")
    for key, kind in (("num_seeds", int), ("base_seed", int), ("config", dict)):
        value = manifest.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise RunFileError(
                f"{path} field {key}={value!r} is not a jaxuav run's: allowed a {kind.__name__}"
            )
    if manifest["num_seeds"] < 1:
        raise RunFileError(f"{path} field num_seeds={manifest['num_seeds']}: allowed >= 1")
    return manifest


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout
    except (OSError, subprocess.CalledProcessError):
        return None


def git_revision() -> str | None:
    out = _git("rev-parse", "HEAD")
    return None if out is None else out.strip()


def git_dirty() -> bool | None:
    """Whether tracked files differ from the revision (``None`` outside a git checkout)."""
    out = _git("status", "--porcelain", "--untracked-files=no")
    return None if out is None else bool(out.strip())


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
        "git_dirty": git_dirty(),
    }


#: Version of the checkpoint layout. Formats 2 and 3 are read and migrated (below); any
#: other version is refused.
CHECKPOINT_FORMAT = 4
_FORMAT_KEY = "__format__"


def _key_parts(suffix: str) -> tuple[str, ...]:
    """``"['params']['output']['kernel']"`` -> ``("params", "output", "kernel")``."""
    return tuple(re.findall(r"\['([^']*)'\]", suffix))


def _from_format_2(arrays: dict[str, np.ndarray], template_leaves) -> dict[str, np.ndarray]:
    """Format 2 to 3: the lazy Adam's head moments, once a tree, are one vector per agent.

    Format 3 keeps the Adam state of every leaf but the one-hot kernel raveled and
    concatenated (``jax.flatten_util.ravel_pytree``: ``jax.tree.leaves`` order, the dict keys
    sorted). A template leaf ``name`` of shape ``[..., P]`` that the file lacks is rebuilt
    from the file's entries ``name['a']['b']…`` in that order, each flattened past the
    leading axes; every other entry is read as it is.
    """
    out = dict(arrays)
    for path, leaf in template_leaves:
        name = jax.tree_util.keystr(path)
        if name in out:
            continue
        parts = sorted((_key_parts(k[len(name) :]), k) for k in arrays if k.startswith(name + "['"))
        if not parts:
            continue
        lead = leaf.shape[:-1]
        out[name] = np.concatenate([np.reshape(out.pop(k), (*lead, -1)) for _, k in parts], axis=-1)
    return out


def _from_format_3(arrays: dict[str, np.ndarray], template_leaves) -> dict[str, np.ndarray]:
    """Format 3 to 4: the lazy Adam's state gains the rows minibatches have drawn.

    Each missing ``….drawn.{order,count,drawn}`` leaf is rebuilt from the moments beside it
    (``….rows.mu``, ``….rows.nu``): a row with a nonzero moment has been drawn, and a row
    with zero moments is one the dense phase may skip or update alike (its step leaves it
    as it is), so the rebuilt state gives the same numbers.
    """
    out = dict(arrays)
    suffixes = tuple(f".drawn.{field}" for field in DrawnRows._fields)
    for path, _ in template_leaves:
        name = jax.tree_util.keystr(path)
        if name in out or not name.endswith(suffixes):
            continue
        prefix = name[: name.rindex(".drawn.")]
        drawn = drawn_from_moments(out[f"{prefix}.rows.mu"], out[f"{prefix}.rows.nu"])
        for field, value in zip(DrawnRows._fields, drawn, strict=True):
            out.setdefault(f"{prefix}.drawn.{field}", value)
    return out


def tree_to_arrays(tree) -> dict[str, np.ndarray]:
    """Flatten a pytree to ``{path: array}`` with named keys (``.params['params']...``).

    A format version is stored beside the leaves, so a changed training state is
    refused on load instead of being read into the wrong fields.
    """
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    arrays = {jax.tree_util.keystr(path): np.asarray(x) for path, x in leaves}
    arrays[_FORMAT_KEY] = np.asarray(CHECKPOINT_FORMAT)
    return arrays


def arrays_to_tree(template, arrays: dict[str, np.ndarray], source="checkpoint"):
    """Inverse of :func:`tree_to_arrays` given a template with the same structure."""
    version = int(arrays[_FORMAT_KEY]) if _FORMAT_KEY in arrays else 1
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    if version == 2:
        arrays, version = _from_format_2(arrays, leaves), 3
    if version == 3:
        arrays, version = _from_format_3(arrays, leaves), CHECKPOINT_FORMAT
    if version != CHECKPOINT_FORMAT:
        raise RunFileError(
            f"{source} has format {version}, this version of jaxuav reads format "
            f"{CHECKPOINT_FORMAT}: resume it with the jaxuav version that wrote it"
        )
    names = [jax.tree_util.keystr(path) for path, _ in leaves]
    stored = set(arrays) - {_FORMAT_KEY}
    missing, unexpected = sorted(set(names) - stored), sorted(stored - set(names))
    if missing or unexpected:
        raise RunFileError(
            f"{source} does not match this run's training state: missing {missing[:3]}"
            f"{' …' if len(missing) > 3 else ''}, unexpected {unexpected[:3]}"
            f"{' …' if len(unexpected) > 3 else ''}; was it written by another configuration?"
        )
    restored = []
    for name, (_, leaf) in zip(names, leaves, strict=True):
        value = arrays[name]
        if value.shape != leaf.shape or value.dtype != leaf.dtype:
            raise RunFileError(
                f"{source} entry {name} is {value.dtype}{list(value.shape)}, "
                f"expected {leaf.dtype}{list(leaf.shape)}"
            )
        restored.append(jax.numpy.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, restored)
