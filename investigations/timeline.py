"""Where the seconds of one run go, in every process: timestamps around the driver's calls.

    python investigations/timeline.py --seeds 2                     # the default placement
    python investigations/timeline.py --seeds 1                     # one seed, PJRT_NPROC=1
    git worktree add /tmp/before REV && python investigations/timeline.py --checkout /tmp/before

Runs the command of docs/benchmarks.md ("Both cores") once, with a ``sitecustomize``
module on ``PYTHONPATH`` that every process of the run loads (the workers inherit the
environment). It records when the interpreter started and, from ``train``'s own modules,
each call of a compiled program (the first call of each compiles it, or loads process 0's,
unless it was compiled ahead: ``train.run.compile_share.SharedProgram.compile``, recorded too),
each gather (``train.run.sharding.to_host``), each chunk's files (``train.run.driver._write_chunk``)
and the interpreter's exit. Prints JSON: every process's events in seconds from the
command's start, and the spans docs/benchmarks.md reads:

* ``programs_ready_s``: when each process's first call of each program returned;
* ``programs_compiled_ahead_s``: when each process had each program it compiled (or
  loaded) ahead of its first call;
* ``worker_lag_s``: how much later than process 0 the worker made its first call of the
  chunk program;
* ``gathers_s``: each gather's seconds on process 0, from its call (the chunk it waits
  for was just dispatched) to its return;
* ``tail_s``: from process 0's last gather to the command's exit (the last chunk's files,
  the run's end and every process's exit).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

from cores_throughput import _revision, checkout_root, command, command_env  # from bench/

ROOT = Path(__file__).resolve().parents[1]

#: The module each process of the run loads at start; it imports nothing of JAX's.
SITECUSTOMIZE = """
import atexit, importlib.abc, importlib.machinery, os, sys, time
_log = open(os.path.join(os.environ["JAXUAV_TIMELINE_DIR"], f"{os.getpid()}.txt"), "w")
def mark(event):
    _log.write(f"{time.time():.4f} {event}\\n")
    _log.flush()
mark("interpreter start")
_WRAPPED = {"train.run.sharding": ("to_host",), "train.run.driver": ("_write_chunk",)}
def _timed(module, name):
    inner = getattr(module, name)
    def call(*args, **kwargs):
        mark(f"{name} start")
        out = inner(*args, **kwargs)
        mark(f"{name} end")
        return out
    setattr(module, name, call)
def _programs(module):
    name = "compiled_once" if hasattr(module, "compiled_once") else "compiled_first_by_process_0"
    wrapped = getattr(module, name)
    count = [0]
    def wrap(fn, *args, **kwargs):
        inner, calls = wrapped(fn, *args, **kwargs), [0]
        count[0] += 1
        number = count[0]
        def call(*args):
            calls[0] += 1
            if calls[0] > 1:
                return inner(*args)
            mark(f"program {number} start")
            out = inner(*args)
            mark(f"program {number} end")
            return out
        def compile(*args):  # a program compiled ahead of its first call
            mark(f"program {number} compile start")
            inner.compile(*args)
            mark(f"program {number} compile end")
        def compile_if_owner(*args):
            if jax_process_index() == inner.owner:
                compile(*args)
        if hasattr(inner, "compile"):
            call.compile = compile
        if hasattr(inner, "compile_if_owner"):
            call.compile_if_owner = compile_if_owner
        return call
    setattr(module, name, wrap)
def jax_process_index():
    return sys.modules["jax"].process_index()
class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path, target=None):
        if fullname not in _WRAPPED and fullname != "train.run.compile_share":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None:
            return None
        execute = spec.loader.exec_module
        def exec_module(module):
            execute(module)
            for name in _WRAPPED.get(fullname, ()):
                _timed(module, name)
            if fullname == "train.run.compile_share":
                _programs(module)
        spec.loader.exec_module = exec_module
        return spec
sys.meta_path.insert(0, _Finder())
atexit.register(mark, "exit")
"""


def recorded(seeds: int, episodes: int, chunk: int, root: Path, scratch: Path):
    """``(cmd, env, events)``: the command from ``root``, run with :data:`SITECUSTOMIZE`,
    its environment, and the directory where each of its processes logs its events."""
    site, events, out = (scratch / d for d in ("site", "events", "out"))
    for d in (site, events, out):
        d.mkdir()
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = command_env(root, JAXUAV_TIMELINE_DIR=str(events))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{root}"
    if seeds == 1:
        env["PJRT_NPROC"] = "1"
    return command(seeds, episodes, chunk, out, "--no-progress"), env, events


def run(seeds: int, episodes: int, chunk: int, root: Path) -> dict:
    """One run of the command from ``root``; the events of each of its processes."""
    with tempfile.TemporaryDirectory() as scratch:
        cmd, env, events = recorded(seeds, episodes, chunk, root, Path(scratch))
        start = time.time()
        done = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
        wall = time.time() - start
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
        processes = [_events(path, start) for path in sorted(events.iterdir())]
    processes.sort(key=lambda p: p[0][0])  # process 0 started first: it starts the others
    return {"wall_s": wall, "events": processes}


def _events(path: Path, start: float) -> list:
    rows = (line.split(" ", 1) for line in path.read_text().splitlines())
    return [[round(float(t) - start, 4), event] for t, event in rows]


def _program_events(events: list, end: str) -> dict:
    """``{"program N <end>": seconds}``; ``end`` is ``"end"`` (first call) or ``"compile end"``."""
    pattern = re.compile(rf"program \d+ {end}")
    return {e: t for t, e in events if pattern.fullmatch(e)}


def spans(timeline: dict) -> dict:
    """The spans of the module's docstring, from :func:`run`'s events."""
    ready = [_program_events(events, "end") for events in timeline["events"]]
    compiled = [_program_events(events, "compile end") for events in timeline["events"]]
    process_0 = timeline["events"][0]
    starts = [t for t, e in process_0 if e == "to_host start"]
    ends = [t for t, e in process_0 if e == "to_host end"]
    out = {
        "programs_ready_s": ready,
        "programs_compiled_ahead_s": compiled,
        "gathers_s": [round(b - a, 4) for a, b in zip(starts, ends, strict=True)],
        "tail_s": round(timeline["wall_s"] - ends[-1], 4),
    }
    if len(ready) > 1:
        last = f"program {len(ready[0])} end"
        out["worker_lag_s"] = round(ready[1][last] - ready[0][last], 4)
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--chunk-episodes", type=int, default=50)
    p.add_argument("--checkout", type=Path, help="run the command from this checkout")
    args = p.parse_args(argv)
    root = ROOT if args.checkout is None else checkout_root(args.checkout)
    timeline = run(args.seeds, args.episodes, args.chunk_episodes, root)
    report = {"benchmark": "timeline", "seeds": args.seeds, "revision": _revision(root)}
    report.update(spans(timeline), **timeline)
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
