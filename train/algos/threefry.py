"""Threefry lowered unrolled on the CPU too: the same random bits, fewer ops per draw.

JAX lowers its default PRNG hash (``threefry2x32``) on the CPU as a rolled
``fori_loop`` of 5 rounds, to keep compile times short, and unrolled on every other
backend. Inside a scan-compiled training step each random draw (the key split, the
ε-greedy draws, the minibatch indices) then becomes a 5-trip while loop whose
per-iteration copies and bookkeeping cost more than the hash itself: on a 2-core x86
CPU about a tenth of a paper training step (docs/benchmarks.md, "Where a paper step's
time goes").

:func:`unroll_on_cpu` registers JAX's own unrolled lowering (the one GPUs and TPUs use)
for the CPU. The arithmetic is the same, so every key and every draw is bit-identical
(tested against a process that does not call it). It relies on two private names of
``jax._src``; if a JAX release moves them it does nothing and says so in
:data:`UNROLLED`.
"""

from __future__ import annotations

#: Whether the unrolled lowering is registered for the CPU in this process.
UNROLLED = False


def unroll_on_cpu() -> bool:
    """Register the unrolled ``threefry2x32`` lowering for the CPU; returns :data:`UNROLLED`.

    Idempotent. Affects programs compiled after the call in this process.
    """
    global UNROLLED
    if UNROLLED:
        return True
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as threefry
    except ImportError:  # a JAX release that moved them: keep the default lowering
        return False
    rule = getattr(threefry, "_threefry2x32_lowering_rule", None)
    primitive = getattr(threefry, "threefry2x32_p", None)
    if rule is None or primitive is None:
        return False
    mlir.register_lowering(primitive, rule, platform="cpu")
    UNROLLED = True
    return True
