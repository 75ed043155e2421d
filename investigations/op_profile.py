"""Where a paper training step's time goes, per compiled operation (XLA's own profile).

``investigations/step_profile.py`` builds the step up stage by stage; XLA compiles each build-up
differently, so its last increments are not additive. This script instead profiles the
trainer's own steady-state chunk (``bench/train_throughput.py``'s ``ours``: the paper
preset, the exact lazy Adam past its bias-corrected phases, 1 seed) with
``jax.profiler``: XLA's CPU runtime records every operation (a fused loop, a matrix
product, a copy) of the compiled step as it runs. Each operation of the step's loop body
is put in one class by what its HLO computes:

* ``matmul``: a matrix product (a YNNPACK fusion or XLA's own ``dot``);
* ``head_elementwise``: an elementwise loop over the output layer's ``[.., 500, 12]``
  kernel, or over the head's Adam vector (``[.., 6512]``: the output layer and the input
  bias raveled, :mod:`train.optim.lazy_adam`) and the kernel's copy into it
  (``[.., 6000]``): optax's Adam on the head;
* ``table_rows``: a loop over 500-wide rows: the gathers and scatters of rows of the
  ``1936 × 500`` tables (the kernel and its lazy moments), the catch-up, the rows' Adam,
  the hidden layer's ReLU;
* ``copy``: a copy XLA inserts to carry a value from one step to the next;
* ``other``: the environment, acting, the memory, the keys and the metric sums.

The profiler adds a fixed cost to every operation it records, so the profiled step is
longer than the unprofiled one (both are reported): read the classes as shares of the
profiled step, and the operations as ranks.

    PJRT_NPROC=1 python investigations/op_profile.py --steps 2000 --out results/bench/op_profile.json
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import emit  # noqa: E402

CLASSES = ("matmul", "head_elementwise", "table_rows", "copy", "other")


def computations(hlo: str) -> dict[str, list[str]]:
    """The HLO module's computations: name -> its instruction lines."""
    comps, current = {}, None
    for line in hlo.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if head and not line.startswith(" "):
            current = head.group(1)
            comps[current] = []
        elif line.startswith("}"):
            current = None
        elif current:
            comps[current].append(line)
    return comps


def step_body(comps: dict[str, list[str]]) -> str:
    """The loop body that runs once per environment step (the longest while body)."""
    bodies = [
        m.group(1)
        for lines in comps.values()
        for line in lines
        if (m := re.search(r" while\(.*body=%?([\w.\-]+)", line))
    ]
    return max(bodies, key=lambda b: len(comps[b]))


def classify(line: str, comps: dict[str, list[str]]) -> str:
    """The class of one instruction of the loop body (see the module docstring)."""
    shape = line.split("=", 1)[1].split()[0]
    op = re.search(r"= \S+ ([a-z\-]+)\(", line).group(1)
    called = re.search(r"calls=%?([\w.\-]+)", line)
    inner = "\n".join(comps.get(called.group(1), [])) if called else ""
    if op == "dot" or "__ynn_fusion" in line and " dot(" in inner:
        return "matmul"
    if op == "copy":
        return "copy"
    if re.search(r"[\[,](500,12|6000|6512)\]\{", shape):
        return "head_elementwise"
    if re.search(r"[\[,]500\]\{", shape):
        return "table_rows"
    return "other"


def body_ops(hlo: str) -> dict[str, dict]:
    """Every operation of the step's loop body: name -> ``{shape, op, class}``."""
    comps = computations(hlo)
    free = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant"}
    ops = {}
    for line in comps[step_body(comps)]:
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (\S+) ([a-z\-]+)\(", line)
        if m and m.group(3) not in free:
            ops[m.group(1)] = {
                "shape": m.group(2).split("{")[0],
                "op": m.group(3),
                "class": classify(line, comps),
            }
    return ops


def profile_events(trace_dir: str) -> dict[str, float]:
    """Total µs per recorded event name in the profiler's trace."""
    path = next(Path(trace_dir).rglob("*.trace.json.gz"))
    events = json.load(gzip.open(path))["traceEvents"]
    total = collections.defaultdict(float)
    for event in events:
        if event.get("ph") == "X":
            total[event["name"]] += event["dur"]
    return total


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000, help="steps per episode (one call)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--top", type=int, default=15, help="operations listed by name")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)

    import jax
    from train_throughput import prepare_variant

    play, _ = prepare_variant("ours", 1, args.steps)
    ops = body_ops(play.compiled.as_text())
    unprofiled = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        play()
        unprofiled.append((time.perf_counter() - t0) / args.steps * 1e6)
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir)
        play()
        jax.profiler.stop_trace()
        recorded = profile_events(trace_dir)
    per_op = {n: recorded.get(n, 0.0) / args.steps for n in ops}
    by_class = {c: {"ops": 0, "us_per_step": 0.0} for c in CLASSES}
    for name, info in ops.items():
        by_class[info["class"]]["ops"] += 1
        by_class[info["class"]]["us_per_step"] += per_op[name]
    profiled = sum(per_op.values())
    for row in by_class.values():
        row["share"] = row["us_per_step"] / profiled
    top = sorted(ops, key=lambda n: -per_op[n])[: args.top]
    report = {
        "command": "PJRT_NPROC=1 python investigations/op_profile.py "
        + " ".join(argv or sys.argv[1:]),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "steps": args.steps,
        "ops_in_step": len(ops),
        "unprofiled_us_per_step": min(unprofiled),
        "profiled_ops_us_per_step": profiled,
        "by_class": by_class,
        "top_ops": [{"name": n, **ops[n], "us_per_step": per_op[n]} for n in top],
    }
    return emit(report, args.out)


if __name__ == "__main__":
    main()
