"""Wall time of one compiled training chunk, shared by the throughput benchmarks."""

from __future__ import annotations

import time


def chunk_times(config, num_seeds: int, repeats: int, mesh=None) -> list[float]:
    """Seconds per call of the driver's compiled chunk, after one compile-and-warm-up call.

    ``config.chunk_episodes`` episodes per call; ``mesh`` shards the seeds
    (:func:`train.sharding.seed_mesh`). Every call replays episode 0 of the schedule.
    """
    import jax

    from train import driver
    from train.dqn import seed_keys

    init_seeds, run_seeds = driver.compiled_chunk(config, mesh)
    carry = init_seeds(seed_keys(0, num_seeds))
    carry, _ = run_seeds(carry, 0)  # compile and warm up
    jax.block_until_ready(carry)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        carry, metrics = run_seeds(carry, 0)
        jax.block_until_ready((carry, metrics))
        times.append(time.perf_counter() - start)
    return times
