"""Ctrl-C and SIGTERM in a command: stop now, leave the run resumable, one line, 130 or 143.

A Python ``KeyboardInterrupt`` arrives only between bytecodes, so it waits out a chunk
or a compilation, and unwinding through XLA's threads can crash the interpreter. So
:func:`install` blocks SIGINT and SIGTERM in the main thread before JAX starts its
threads (they inherit the mask) and waits for them in a thread of its own. When one
arrives it stops the child processes the command started, prints one line and exits
with ``128 + signal`` at once, without unwinding.

That is safe because every run file is written atomically: a stop at any moment
leaves the previous complete version. The one place where two files must change
together, the checkpoint's rotation, runs inside :func:`deferred`, and a signal that
arrives there takes effect when it ends.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
from collections.abc import Callable

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_lock = threading.RLock()
_state = {"installed": False, "deferred": 0, "pending": None, "episodes_done": 0}
_children: list = []
_directories: list = []
_message: list[Callable[[int], str | None]] = [lambda done: None]


def install(message: Callable[[int], str | None]) -> None:
    """Handle SIGINT and SIGTERM for the rest of the process (call it before JAX starts).

    ``message(episodes_done)`` gives the line printed on stderr (``None``: print nothing).
    Only a command's entry point calls this: a library caller keeps its own handlers.
    """
    _message[0] = message
    if _state["installed"]:
        return
    _state["installed"] = True
    # A thread started before this call (an import may start some) can still receive
    # the signal: Python then runs this handler in the main thread, at its next bytecode.
    for signum in _SIGNALS:
        signal.signal(signum, lambda signum, frame: _arrived(signum))
    signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    threading.Thread(target=_wait, name="jaxuav-signals", daemon=True).start()


def set_message(message: Callable[[int], str | None]) -> None:
    """Replace the line printed when a signal stops the command."""
    _message[0] = message


def add_children(processes) -> None:
    """Processes (``subprocess.Popen``) to stop with the command."""
    _children.extend(processes)


def remove_on_stop(directory) -> None:
    """A temporary directory the command made, removed once its children have stopped."""
    _directories.append(directory)


def progress(episodes_done: int) -> None:
    """Record that the run's files now hold ``episodes_done`` episodes."""
    _state["episodes_done"] = episodes_done


@contextlib.contextmanager
def deferred():
    """A block that a signal does not interrupt: it takes effect when the block ends."""
    with _lock:
        _state["deferred"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["deferred"] -= 1
            pending = _state["pending"] if _state["deferred"] == 0 else None
        if pending is not None:
            _stop(pending)


def _wait() -> None:
    while True:
        _arrived(signal.sigwait(_SIGNALS))


def _arrived(signum: int) -> None:
    with _lock:
        if _state["deferred"]:
            _state["pending"] = signum
            return
    _stop(signum)


def _stop(signum: int) -> None:
    line = _message[0](_state["episodes_done"])
    if line:
        sys.stderr.write(f"{signal.Signals(signum).name}: {line}\n")
    sys.stderr.flush()
    # The main thread runs on until the exit: what it says about the workers it loses
    # (a failed collective) is noise, so stderr goes quiet from here.
    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
    for process in _children:
        with contextlib.suppress(OSError):
            process.terminate()
    for process in _children:
        with contextlib.suppress(Exception):
            process.wait(timeout=10)
    for directory in _directories:
        shutil.rmtree(directory, ignore_errors=True)
    os._exit(128 + signum)
