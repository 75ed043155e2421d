"""A command's CPU time, core clock and instructions, from Linux ``perf stat``.

Used by ``investigations/cores_throughput.py --counters``. ``perf stat`` counts every thread of
the command and of the processes it starts (the workers included), in counting mode,
which costs the command next to nothing. From its three counts:

* ``cpu_s``: CPU seconds of all those threads (``task-clock``);
* ``cores_used``: ``cpu_s`` over the command's wall seconds;
* ``clock_ghz``: core cycles per CPU second, the clock the cores ran at on average
  while the command ran on them (a virtual machine's counters give the host core's);
* ``ipc``: instructions per cycle;
* ``steal_s``: seconds, summed over the machine's CPUs, in which the hypervisor ran
  something else on them while the command ran (``/proc/stat``'s steal time; 0 on a
  machine of its own).

A virtual CPU's cycle counter stops while the host runs something else on its core, so
in a virtual machine ``clock_ghz`` falls with steal time as well as with the core's
clock; ``steal_s`` tells the two apart. Two busy cores may run at a lower clock than
one busy core beside an idle one, and nothing in a program changes either; the
benchmark's ``clock_ratio_per_round`` is that loss.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

EVENTS = ("task-clock", "cycles", "instructions")


def available() -> str | None:
    """``None`` if ``perf stat`` counts :data:`EVENTS` here, else why not (one line)."""
    if shutil.which("perf") is None:
        return "perf is not on PATH (Debian's package linux-perf)"
    probe = subprocess.run(
        ["perf", "stat", "-x", ",", "-e", ",".join(EVENTS), "true"],
        capture_output=True,
        text=True,
    )
    try:
        parse(probe.stderr)
    except ValueError as err:
        return f"perf stat cannot count here: {err}"
    return None


def prefix(out: Path) -> list[str]:
    """The command line that runs a command under ``perf stat``, its counts to ``out``."""
    return ["perf", "stat", "-x", ",", "-o", str(out), "-e", ",".join(EVENTS), "--"]


def parse(text: str) -> dict[str, float]:
    """The counts of ``perf stat -x ,`` output: ``task-clock`` in ms, the others as counts.

    Raises ValueError if an event is missing or was not counted (``<not supported>``,
    ``<not counted>``: a machine without those counters).
    """
    counts = {}
    for line in text.splitlines():
        fields = line.split(",")
        if len(fields) < 3 or line.startswith("#"):
            continue
        event = fields[2].split(":")[0]
        if event in EVENTS:
            try:
                counts[event] = float(fields[0])
            except ValueError:
                raise ValueError(f"{event} was {fields[0]}") from None
    missing = [event for event in EVENTS if event not in counts]
    if missing:
        raise ValueError(f"no count of {', '.join(missing)}")
    return counts


#: The statistics :func:`derived` gives one run, in the module docstring's order.
FIELDS = ("cpu_s", "cores_used", "clock_ghz", "ipc", "instructions", "steal_s")


def derived(counts: dict[str, float], wall_s: float, steal_s: float) -> dict[str, float]:
    """The module docstring's statistics (:data:`FIELDS`) of one run, from :func:`parse`'s
    counts, its wall seconds and the machine's steal seconds meanwhile."""
    cpu_s = counts["task-clock"] / 1e3
    return {
        "cpu_s": cpu_s,
        "cores_used": cpu_s / wall_s,
        "clock_ghz": counts["cycles"] / cpu_s / 1e9,
        "ipc": counts["instructions"] / counts["cycles"],
        "instructions": counts["instructions"],
        "steal_s": steal_s,
    }


def steal_seconds(stat: str | None = None) -> float:
    """The machine's steal time so far, in seconds summed over its CPUs (``/proc/stat``,
    or its text ``stat``); 0 where the kernel does not report it."""
    if stat is None:
        try:
            stat = Path("/proc/stat").read_text()
        except OSError:
            return 0.0
    fields = stat.splitlines()[0].split()  # "cpu user nice system idle iowait irq softirq steal"
    if fields[0] != "cpu" or len(fields) < 9:
        return 0.0
    return int(fields[8]) / os.sysconf("SC_CLK_TCK")
