"""Wall time of one compiled training chunk, shared by the throughput benchmarks."""

from __future__ import annotations

import time

#: Timed chunks start at this Adam step count: past the lazy optimiser's bias-corrected
#: phases (18 013 steps), where more than 99.98 % of a 50 000-episode run is spent.
STEADY_COUNT = 20_000


def steady_episode(config) -> int:
    """The first episode whose Adam step count is at least :data:`STEADY_COUNT`."""
    return -(-(STEADY_COUNT + config.batch_size - 1) // config.steps_per_episode)


def chunk_times(config, num_seeds: int, repeats: int, mesh=None) -> list[float]:
    """Seconds per call of the driver's compiled chunk, in the run's steady state.

    ``config.chunk_episodes`` episodes per call; ``mesh`` shards the seeds
    (:func:`train.run.sharding.seed_mesh`). The first call compiles, warms up and fills
    the memory; then the Adam step count jumps to that of :func:`steady_episode`
    (:func:`train.algos.dqn.continue_at`) and the timed calls play on from there.
    """
    import jax

    from train.algos.dqn import continue_at, seed_keys
    from train.run import driver, sharding

    init_seeds, run_seeds = driver.compiled_chunk(config, mesh)
    carry = init_seeds(seed_keys(0, num_seeds))
    carry, _ = run_seeds(carry, 0)  # compile and warm up
    first = steady_episode(config)
    carry = sharding.place(continue_at(config, sharding.to_host(carry), first), mesh)
    carry, _ = run_seeds(carry, first)  # warm up in the steady phase
    first += config.chunk_episodes
    jax.block_until_ready(carry)
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        carry, metrics = run_seeds(carry, first + i * config.chunk_episodes)
        jax.block_until_ready((carry, metrics))
        times.append(time.perf_counter() - start)
    return times
