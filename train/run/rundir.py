"""Output directories: ``OUT/NAME`` checked before anything is written, replaced only if jaxuav's.

``train.dqn``, ``train.sweep`` and ``train.study`` each write one directory
``OUT/NAME``. :func:`check` validates it before any work and writes nothing:

* ``NAME`` is a plain directory name: no path separator, not ``.`` or ``..``, no
  longer than the filesystem allows;
* ``OUT`` is a directory, or can be created, and the user may write in it;
* an existing, non-empty ``OUT/NAME`` is replaced only with ``overwrite``, only if it is
  an output of the same command (its marker file parses and holds that command's keys)
  and only if every file in it is one that command writes. Anything else is refused
  by name, so that nothing a user saved there is deleted. A file is the command's own if
  it is one of the names it writes, a chunk file of its numbering, an interrupted atomic
  write of one of those (``.NAME.<token>.tmp``), or a name listed in the folder's
  :data:`LEDGER` (what ``figures.episode`` adds to a run). No other pattern matches: a
  user's ``.my.notes.tmp`` or ``episode-seed7.png`` is refused by name.
* ``OUT/NAME`` may be a symlink: then the output it points to is checked and replaced
  (the link is kept), and a dangling link is refused.

:func:`create` then replaces by rename-then-delete: the old directory is renamed to a
hidden sibling, the new one is created, and only then are the old one's own files
deleted. A failure before the rename leaves the old output whole; after it, the new
output is in place.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import secrets
import tempfile
from pathlib import Path

from train.run import signals


@dataclasses.dataclass(frozen=True)
class OutputKind:
    """What one command writes: its marker file, the keys that mark it, all its files."""

    command: str
    marker: str
    marker_keys: tuple[str, ...]
    files: tuple[str, ...]
    hidden: str = r"(?!)"  # hidden files of the command's own (none by default)
    numbered: str = r"(?!)"  # files one per chunk (none by default)

    def owns(self, name: str, ledger: frozenset = frozenset()) -> bool:
        """Whether ``name`` is this command's file (or an interrupted write of one)."""
        interrupted = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]+\.tmp", name)
        if interrupted is not None and interrupted.group(1) != name:
            return self._own_name(interrupted.group(1), ledger)
        return self._own_name(name, ledger)

    def _own_name(self, name: str, ledger: frozenset) -> bool:
        return (
            name in self.files
            or name in ledger
            or name == LEDGER
            or any(
                re.fullmatch(pattern, name) is not None for pattern in (self.hidden, self.numbered)
            )
        )


#: The list of the files that other commands (``figures.episode``) added to an output.
LEDGER = ".jaxuav-files.json"


def ledger_names(path: Path) -> frozenset:
    """The names :func:`record_owned` listed in ``path``'s :data:`LEDGER` (none if unreadable)."""
    try:
        names = json.loads((Path(path) / LEDGER).read_text())
    except (OSError, ValueError):
        return frozenset()
    return (
        frozenset(n for n in names if isinstance(n, str))
        if isinstance(names, list)
        else frozenset()
    )


def record_owned(path: Path, *names: str) -> None:
    """List ``names`` (files just written into the output ``path``) as the project's own."""
    listed = sorted(ledger_names(path) | set(names))
    fd, tmp = tempfile.mkstemp(dir=path, prefix=f".{LEDGER}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(listed, f)
    os.replace(tmp, Path(path) / LEDGER)


RUN = OutputKind(
    "train.dqn",
    "manifest.json",
    ("config", "num_seeds"),
    (
        "manifest.json",
        "metrics.npz",
        "checkpoint.npz",
        "checkpoint.prev.npz",
        "params.msgpack",
        "benchmarks.json",
        "figure1.png",
    ),
    numbered=r"metrics\.\d{9}\.npz",  # train.run.metrics_log.CHUNK_NAME
)
SWEEP = OutputKind(
    "train.sweep",
    "sweep.json",
    ("args", "configs"),
    ("sweep.json", "sweep.csv", "results.json", "sweep.png"),
)
STUDY = OutputKind(
    "train.study",
    "study.json",
    ("args", "runs"),
    ("study.json", "study.csv", "study.png", "panel.png"),
    hidden=r"\.worker-\d+\.json",
)


def name_max(directory: Path) -> int:
    """The longest file name the filesystem of ``directory`` (or its nearest parent) takes."""
    existing = _nearest_existing(directory)
    try:
        return os.pathconf(existing, "PC_NAME_MAX")
    except (OSError, ValueError):
        return 255


def _nearest_existing(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists():
        path = path.parent
    return path


def check_name(name: str, out: Path) -> None:
    """``ValueError`` unless ``name`` is a plain directory name inside ``out``."""
    limit = name_max(out)
    separators = {os.sep, os.altsep or os.sep, "\0"}
    if name in ("", ".", "..") or any(s in name for s in separators):
        raise ValueError(
            f"--name {name!r} is not allowed: a plain directory name inside --out "
            "(no path separator, not '.' or '..')"
        )
    if len(os.fsencode(name)) > limit:
        raise ValueError(
            f"--name is {len(os.fsencode(name))} bytes long: allowed at most {limit} "
            "(the filesystem's limit)"
        )


def check_out(out: Path) -> None:
    """``ValueError`` unless ``out`` is (or can be created as) a directory the user may write."""
    out = Path(out)
    existing = _nearest_existing(out)
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} is a file: allowed a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: {existing} is not writable")


def is_output(path: Path, kind: OutputKind) -> bool:
    """Whether ``path`` holds ``kind``'s marker file with its keys."""
    try:
        marker = json.loads((Path(path) / kind.marker).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(marker, dict) and all(k in marker for k in kind.marker_keys)


def check(out: Path, name: str, kind: OutputKind, overwrite: bool) -> Path:
    """``OUT/NAME`` after every check of the module docstring; writes nothing."""
    check_out(out)
    check_name(name, out)
    path = Path(out) / name
    if path.is_symlink():
        if not path.exists():
            raise ValueError(
                f"{path} is a symlink to nothing ({os.readlink(path)}): nothing was written"
            )
        path = path.resolve()  # the output it points to is the one checked and replaced
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} is a file: --name must name a directory")
    if not path.exists() or not any(path.iterdir()):
        return path
    if not overwrite:
        raise ValueError(
            f"{path} already exists; pass --overwrite to replace it"
            + (" or --resume to continue it" if kind is RUN else "")
        )
    if not is_output(path, kind):
        raise ValueError(
            f"--overwrite replaces only an output of {kind.command}, and {path} is not one "
            f"(no {kind.marker} of {kind.command}): nothing was deleted"
        )
    ledger = ledger_names(path)
    foreign = sorted(
        child.name
        for child in path.iterdir()
        if child.is_dir() or not kind.owns(child.name, ledger)
    )
    if foreign:
        raise ValueError(
            f"--overwrite replaces only what {kind.command} wrote, and {path} also holds "
            f"{foreign[0]!r}{' and more' if len(foreign) > 1 else ''}: move it away first "
            "(nothing was deleted)"
        )
    return path


def create(out: Path, name: str, kind: OutputKind, overwrite: bool) -> Path:
    """Check ``OUT/NAME`` (:func:`check`) and create it, replacing an old output of ``kind``."""
    path = check(out, name, kind, overwrite)
    if path.exists() and any(path.iterdir()):
        old = path.with_name(f".jaxuav-replaced-{secrets.token_hex(4)}")
        with signals.deferred():  # never stopped with the old output renamed and no new one
            os.rename(path, old)
            path.mkdir()
        ledger = ledger_names(old)
        for child in old.iterdir():
            if kind.owns(child.name, ledger):
                child.unlink()
        old.rmdir()
    path.mkdir(parents=True, exist_ok=True)
    return path
