"""What the shape of a leaf costs XLA's CPU loops: optax's Adam and the head's products.

The output layer's kernel is ``[hidden, actions]`` = ``[500, 12]`` per drone, two drones
vmapped. ``investigations/op_profile.py`` finds its Adam update among the step's largest costs.
This times, in one ``jit(lax.scan)`` of ``--steps`` steps on one thread, the same numbers
laid out differently:

* ``optax.adam`` (update and ``apply_updates``) on 12 000 weights shaped
  ``[2, 500, 12]`` (the trainer's), ``[2, 12, 500]``, ``[2, 6000]``, ``[12000]``;
* the head's two backward products for a batch of 10 (``dh = dq Wᵀ`` and ``dW = hᵀ dq``)
  with the kernel stored ``[2, 500, 12]`` and ``[2, 12, 500]``.

Each step also scales its inputs, so that nothing is loop-invariant; ``baseline`` is that
scaling alone. µs per step, best of ``--repeats``.

    PJRT_NPROC=1 python investigations/layout_cost.py --out results/bench/layout_cost.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from report import emit

ADAM_SHAPES = ((2, 500, 12), (2, 12, 500), (2, 6000), (12000,))


def time_scan(step, carry, steps: int, repeats: int) -> float:
    import jax

    run = jax.jit(lambda c: jax.lax.scan(lambda c, _: (step(c), None), c, None, length=steps)[0])
    carry = jax.block_until_ready(run(carry))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(run(carry))
        best = min(best, time.perf_counter() - t0)
    return best / steps * 1e6


def adam_cases(steps: int, repeats: int) -> dict:
    import jax.numpy as jnp
    import optax

    adam = optax.adam(1e-4)
    out = {}
    for shape in ADAM_SHAPES:
        weights = jnp.full(shape, 0.01)

        def step(carry):
            w, state = carry
            updates, state = adam.update(w * 1e-3 + 1e-4, state, w)
            return optax.apply_updates(w, updates), state

        def baseline(carry):
            w, state = carry
            return w * 0.9999, state

        carry = (weights, adam.init(weights))
        key = "x".join(map(str, shape))
        out[key] = time_scan(step, carry, steps, repeats)
        out[key + "_baseline"] = time_scan(baseline, carry, steps, repeats)
    return out


def backward_cases(steps: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    hidden = jax.random.normal(jax.random.key(0), (2, 10, 500))
    kernel = jax.random.normal(jax.random.key(1), (2, 500, 12)) * 0.01

    def stored_in_out(carry):  # kernel [2, 500, 12], the trainer's layout
        h, w = carry
        dq = h[..., :12]
        dh = jnp.einsum("bik,bjk->bij", dq, w)
        dw = jnp.einsum("bij,bik->bjk", h, dq)
        return h + 1e-3 * dh, w + 1e-6 * dw

    def stored_out_in(carry):  # kernel [2, 12, 500]
        h, w = carry
        dq = h[..., :12]
        dh = jnp.einsum("bik,bkj->bij", dq, w)
        dw = jnp.einsum("bik,bij->bkj", dq, h)
        return h + 1e-3 * dh, w + 1e-6 * dw

    def baseline(carry):
        h, w = carry
        return h + 1e-3, w * 0.9999

    return {
        "kernel_500x12": time_scan(stored_in_out, (hidden, kernel), steps, repeats),
        "kernel_12x500": time_scan(
            stored_out_in, (hidden, jnp.swapaxes(kernel, 1, 2)), steps, repeats
        ),
        "baseline": time_scan(baseline, (hidden, kernel), steps, repeats),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    import jax

    report = {
        "command": "PJRT_NPROC=1 python investigations/layout_cost.py "
        + " ".join(argv or sys.argv[1:]),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "us_per_step": {
            "adam_update_and_apply": adam_cases(args.steps, args.repeats),
            "head_backward_products": backward_cases(args.steps, args.repeats),
        },
    }
    return emit(report, args.out)


if __name__ == "__main__":
    main()
