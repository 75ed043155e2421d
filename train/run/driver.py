"""Chunked running: one compiled chunk function, a checkpoint after every chunk, resume.

``run(config, run_dir, seeds)`` trains ``num_seeds`` seeds (a vmap axis) in
chunks of ``config.chunk_episodes`` episodes through **one** compiled program,
writing metrics and the full carry atomically after each chunk, with a progress
line on stderr. ``resume(run_dir)`` picks up at the last finished chunk; the
result is bit-identical to an uninterrupted run (tested with SIGKILL).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from train.algos.registry import family
from train.config import DQNConfig, chunk_size
from train.run import compile_share, io, metrics_log, rundir, sharding, signals


class Progress:
    """A one-line progress bar: episodes done, mean episode reward of the last chunk, ETA."""

    def __init__(self, total: int, start_done: int = 0, stream=sys.stderr, width: int = 30):
        self.total, self.start_done, self.stream, self.width = total, start_done, stream, width
        self.start = time.perf_counter()

    def update(self, done: int, mean_reward: float) -> None:
        elapsed = time.perf_counter() - self.start
        rate = (done - self.start_done) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        filled = int(self.width * done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(
            f"\r[{bar}] {done}/{self.total} episodes | mean episode reward {mean_reward:10.2f} "
            f"| {elapsed:7.1f} s | ETA {eta:7.1f} s"
        )
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def check_run(config: DQNConfig, num_seeds: int, mesh=None) -> None:
    """Everything about a new run that can be checked before its directory is made.

    ``ValueError`` names the field: the chunk size, the seed count over the devices and
    the memory the training state needs.
    """
    chunk_size(config)
    sharding.check_seeds(num_seeds, mesh)
    check_memory(config, num_seeds)


def default_seeds_per_call() -> int | None:
    """Seeds one compiled chunk call computes: 1 on a CPU, every seed elsewhere (``None``).

    A CPU runs a vmap over seeds no faster than the seeds one after another (the step is
    bound by per-op cost, not arithmetic; docs/benchmarks.md), and one seed per call makes
    every seed's numbers independent of how many seeds share a device: a run over one
    device and over several, or a seed trained alone, agree bit for bit. An accelerator
    batches the seeds of a device into one call.
    """
    return 1 if jax.default_backend() == "cpu" else None


def compiled_chunk(config: DQNConfig, mesh=None, seeds_per_call: int | str | None = "auto"):
    """``(init_seeds(keys) -> carry, chunk(carry, first) -> (carry, metrics))``, vmapped, jitted.

    With a ``mesh`` (:func:`train.run.sharding.seed_mesh`) the seed axis of the carry and
    the metrics is sharded over its devices and every device runs the same compiled
    chunk on its own seeds (:func:`train.run.sharding.per_device`); the numbers do not change.
    ``seeds_per_call`` (``None``: all of a device's seeds; ``"auto"``:
    :func:`default_seeds_per_call`) is how many seeds one call of the compiled chunk
    computes; it is part of a run's numbers, so a run keeps it (the manifest's
    ``seeds_per_call``).
    """
    if seeds_per_call == "auto":
        seeds_per_call = default_seeds_per_call()
    init, run = family(config).make_chunk(config)
    chunk = chunk_size(config)
    # Every chunk of the run lies in these episodes, so the program compiles only the
    # optimiser phases they reach (train.algos.dqn.episode_plan).
    episodes = (0, config.num_episodes)

    def init_from_key_data(key_data):
        return init(jax.random.wrap_key_data(key_data))

    jitted_init = jax.jit(jax.vmap(init_from_key_data))
    # One program for every chunk of the run; each episode plays each optimiser phase's
    # steps in that phase's code (train.algos.dqn.run_episode). The carry is donated: each chunk
    # updates weights, moments and memories in place.
    jitted_run = jax.jit(
        jax.vmap(lambda carry, first: run(carry, chunk, first, episodes=episodes), (0, None)),
        donate_argnums=0,
    )
    # The default placement compiles each program in one process, for all: the chunk
    # program in process 0 and, meanwhile, the init program in a worker.
    jitted_init = compile_share.compiled_once(jitted_init, by=1)
    jitted_run = compile_share.compiled_once(jitted_run, by=0)

    def init_seeds(keys):
        key_data = jax.random.key_data(keys)
        if mesh is None:
            carry = jitted_init(key_data)
        else:
            if compile_share.active() and seeds_per_call is not None:
                # Each program's owner compiles it now, so the two compile at once.
                init_args, run_args = _local_call_arguments(
                    init_from_key_data, key_data, mesh, seeds_per_call
                )
                jitted_init.compile_if_owner(init_args)
                jitted_run.compile_if_owner(*run_args)
            carry = sharding.per_device(
                jitted_init, mesh, sharding.place(np.asarray(key_data), mesh)
            )
        # Fresh buffers per leaf: jit may return target_params and params as one buffer,
        # which a donating call would then be handed twice.
        return jax.tree.map(jnp.copy, carry)

    if seeds_per_call is not None:
        device_run = _in_groups(jitted_run, seeds_per_call)
    elif mesh is not None:
        device_run = _at_least_two_seeds(jitted_run)
    else:
        device_run = jitted_run
    if mesh is None:
        return init_seeds, device_run

    def run_seeds(carry, first):
        return sharding.per_device(device_run, mesh, carry, first)

    return init_seeds, run_seeds


def _local_call_arguments(init_from_key_data, key_data, mesh, seeds_per_call: int):
    """The abstract arguments of the init call and of one chunk call on this process.

    ``(key_data, (carry, first))``: shapes, dtypes, weak types and shardings as
    :func:`train.run.sharding.per_device` and :func:`_in_groups` hand them to the programs
    on this process's first device, so that a program compiled from them is the one
    the call finds.
    """
    devices = sharding.seed_sharding(mesh).addressable_devices_indices_map((mesh.size,))
    single = jax.sharding.SingleDeviceSharding(next(iter(devices)))

    def placed(leaf, seeds):
        shape = (seeds, *leaf.shape[1:])
        return jax.ShapeDtypeStruct(shape, leaf.dtype, sharding=single, weak_type=leaf.weak_type)

    local_seeds = key_data.shape[0] // mesh.size
    keys = placed(key_data, local_seeds)
    per_call = min(seeds_per_call, local_seeds)
    carry = jax.eval_shape(jax.vmap(init_from_key_data), keys)
    carry = jax.tree.map(lambda leaf: placed(leaf, per_call), carry)
    return keys, (carry, jax.ShapeDtypeStruct((), jnp.int32))


def _in_groups(fn, size: int):
    """``fn`` on a seed batch, called on consecutive groups of ``size`` seeds.

    The calls are dispatched asynchronously, so devices given one group each run at the
    same time (:func:`train.run.sharding.per_device`).
    """

    def grouped(tree, *args):
        num_seeds = jax.tree.leaves(tree)[0].shape[0]
        if num_seeds <= size:
            return fn(tree, *args)
        outputs = [
            fn(jax.tree.map(lambda x, i=i: x[i : i + size], tree), *args)
            for i in range(0, num_seeds, size)
        ]
        return jax.tree.map(lambda *parts: jnp.concatenate(parts), *outputs)

    return grouped


def _at_least_two_seeds(fn):
    """``fn`` on a seed batch, run on a duplicated batch when it holds one seed.

    XLA drops a vmapped axis of size 1 and then lowers the network's dots through
    another kernel, whose last bits differ; with two copies a device holding one
    seed computes exactly what the unsharded run computes for it (``seeds_per_call=None``).
    """

    def padded(tree, *args):
        if jax.tree.leaves(tree)[0].shape[0] != 1:
            return fn(tree, *args)
        doubled = jax.tree.map(lambda x: jnp.concatenate([x, x]), tree)
        return jax.tree.map(lambda x: x[:1], fn(doubled, *args))

    return padded


def carry_template(config: DQNConfig, num_seeds: int):
    """Shapes and dtypes of a run's carry (nothing is computed)."""
    init, _ = family(config).make_chunk(config)
    return jax.eval_shape(jax.vmap(init), family(config).seed_keys(0, num_seeds))


#: A run holds its carry about three times at a chunk's end: on the device, as the
#: host copy for the checkpoint, and as the checkpoint's serialised bytes.
CARRY_COPIES = 3


def physical_memory_bytes() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(config: DQNConfig, num_seeds: int, limit_bytes: int | None = None) -> int:
    """The carry's size in bytes; ``ValueError`` if a run would not fit in memory.

    Computed from the carry's shapes before anything is compiled: the one-hot layer
    grows as cells × users × pilots × (levels + 1) rows of ``hidden_size`` per agent,
    beside Adam's two moments and the target network, times seeds.
    """
    template = carry_template(config, num_seeds)

    def nbytes(tree) -> int:
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))

    size = nbytes(template)
    limit = physical_memory_bytes() if limit_bytes is None else limit_bytes
    if CARRY_COPIES * size <= limit:
        return size
    memory = nbytes(template.memory)
    if memory > size - memory:  # the replay memory dominates: name it
        part = (
            f"replay memory {memory / 2**30:.1f} GiB: buffer_size={config.buffer_size} "
            "transitions per agent"
        )
        advice = "a smaller buffer_size or fewer seeds"
    else:
        part = (
            f"one-hot layer {config.env.num_states} states x hidden_size={config.hidden_size} "
            "per agent, with Adam's moments and the target network"
        )
        advice = "obs_mode='features', a smaller hidden_size or fewer seeds"
    raise ValueError(
        f"the training state of {num_seeds} seed(s) is {size / 2**30:.1f} GiB ({part}); a "
        f"run needs about {CARRY_COPIES}x that and this machine has {limit / 2**30:.1f} GiB: "
        f"use {advice}"
    )


def write_manifest(run_dir: Path, config: DQNConfig, base_seed: int, num_seeds: int, **extra):
    manifest = {
        "config": config.to_dict(),
        "base_seed": base_seed,
        "num_seeds": num_seeds,
        "environment": io.environment_manifest(),
    }
    manifest.update(extra)
    io.atomic_write_json(run_dir / "manifest.json", manifest)
    return manifest


def _joined(parts: list[dict], done: int) -> dict | None:
    """The metrics ``parts`` (each ``[S, episodes, ...]``) as one, in episode order.

    ``parts`` starts at episode 0 unless the earlier episodes' metrics were lost (every
    metrics file moved away); those episodes are kept as NaN.
    """
    if not parts:
        return None
    held = sum(next(iter(p.values())).shape[1] for p in parts)
    if held < done:
        parts = [metrics_log.nan_like(parts[0], done - held), *parts]
    return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[-1]}


def _write_chunk(run_dir: Path, first: int, new, checkpoint, manifest, rotate: bool) -> None:
    """The files of one finished chunk, each atomically, the manifest last."""
    metrics_log.write_chunk(run_dir, first, new)
    latest = run_dir / "checkpoint.npz"
    with signals.deferred():  # a signal between these two leaves both checkpoints
        if rotate and latest.exists():  # one damaged write never loses the run
            os.replace(latest, run_dir / "checkpoint.prev.npz")
        io.atomic_write_npz(latest, checkpoint)
    io.atomic_write_json(run_dir / "manifest.json", manifest)


def _finish(run_dir: Path, params, metrics: dict, manifest: dict) -> None:
    """A finished run's files: its parameters, its metrics joined into one, the manifest."""
    io.atomic_write_bytes(run_dir / "params.msgpack", flax.serialization.to_bytes(params))
    metrics_log.join_into_one(run_dir, metrics)
    manifest["finished"] = True
    io.atomic_write_json(run_dir / "manifest.json", manifest)


def _train_loop(
    config, run_dir, carry, done, metrics, manifest, run_seeds, progress, stop_after, rotate=True
):
    chunk = chunk_size(config)
    writer = sharding.is_writer()
    start, parts = done, [] if metrics is None else [metrics]
    finished = None  # the last chunk's (first episode, metrics, host carry), not yet written

    def write(first, new, host_carry, rotate):
        if writer:
            manifest["episodes_done"] = first + chunk
            _write_chunk(run_dir, first, new, io.tree_to_arrays(host_carry), manifest, rotate)
            signals.progress(first + chunk)
        if progress is not None:
            progress.update(first + chunk, float(np.mean(new["episode_reward"][:, -chunk:, 0])))

    while done < config.num_episodes:
        if stop_after is not None and (done - start) // chunk >= stop_after:
            break
        try:
            carry, new = run_seeds(carry, np.int32(done))
        finally:
            # The chunk just dispatched runs while the one before is written. Its host
            # copy stays valid: a buffer that numpy still views is copied, not donated
            # (tests/test_train.py).
            if finished is not None:
                write(*finished, rotate)
                rotate = True
        new, host_carry = sharding.to_host((new, carry))  # one gather across processes
        parts.append(new)
        finished = (done, new, host_carry)
        done += chunk
    if finished is not None:
        write(*finished, rotate)
    metrics = _joined(parts, done)
    if done >= config.num_episodes:
        # The last chunk's host copy; a resumed run with no chunk left gathers (every
        # process takes part).
        params = finished[2].params if finished is not None else sharding.to_host(carry.params)
        if writer:
            _finish(run_dir, params, metrics, manifest)
    return carry, metrics


def run(
    config: DQNConfig,
    run_dir: Path,
    num_seeds: int,
    base_seed: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    stop_after_chunks: int | None = None,
    mesh=None,
):
    """Train from scratch into a new ``run_dir``; returns ``(carry, metrics)``.

    ``mesh`` shards the seeds over devices (and processes); only process 0 writes.
    """
    check_run(config, num_seeds, mesh)
    run_dir = Path(run_dir)
    placement = _placement(mesh)
    per_call = default_seeds_per_call()
    writer = sharding.is_writer()
    if writer:
        rundir.create(run_dir.parent, run_dir.name, rundir.RUN, overwrite)
        manifest = write_manifest(
            run_dir,
            config,
            base_seed,
            num_seeds,
            episodes_done=0,
            placement=placement,
            seeds_per_call=per_call,
        )
    else:
        manifest = {}
    init_seeds, run_seeds = compiled_chunk(config, mesh, per_call)
    carry = init_seeds(family(config).seed_keys(base_seed, num_seeds))
    bar = Progress(config.num_episodes) if progress and writer else None
    return _train_loop(config, run_dir, carry, 0, None, manifest, run_seeds, bar, stop_after_chunks)


def _placement(mesh) -> dict:
    # Where the run was computed; the numbers do not depend on it.
    return {
        "devices": 1 if mesh is None else int(mesh.size),
        "processes": jax.process_count(),
    }


def load_run(run_dir: Path) -> tuple[DQNConfig, dict]:
    """A run's config and manifest; :class:`train.run.io.RunFileError` if it is not a run."""
    manifest = io.load_manifest(run_dir)
    path = Path(run_dir) / "manifest.json"
    try:
        return DQNConfig.from_dict(manifest["config"]), manifest
    except (KeyError, TypeError, ValueError) as err:
        raise io.RunFileError(f"{path} does not hold a valid jaxuav run config ({err})") from None


def extended(config: DQNConfig, num_episodes: int | None) -> DQNConfig:
    """``config`` run on to ``num_episodes`` (``None``: as saved); ``ValueError`` if it cannot be.

    ε depends only on the global step and every other piece of the training state is in
    the carry, so a run extended to N episodes equals a run of N episodes from the
    start, with its chunk kept (tested).
    """
    if num_episodes is None or num_episodes == config.num_episodes:
        return config
    chunk = min(config.chunk_episodes, config.num_episodes)
    if num_episodes < config.num_episodes or num_episodes % chunk:
        raise ValueError(
            f"--episodes {num_episodes} cannot extend this run of {config.num_episodes} "
            f"episodes: allowed a larger multiple of its chunk of {chunk} episodes"
        )
    return dataclasses.replace(config, num_episodes=num_episodes, chunk_episodes=chunk)


def _load_checkpoint(run_dir: Path, config: DQNConfig, num_seeds: int):
    """``(host carry, episodes done, whether checkpoint.npz is good)``, or ``None`` if none.

    A damaged or missing ``checkpoint.npz`` falls back to ``checkpoint.prev.npz`` (one
    chunk earlier), with a line on stderr; ``RunFileError`` if neither loads.
    """
    template = carry_template(config, num_seeds)
    latest, prev = run_dir / "checkpoint.npz", run_dir / "checkpoint.prev.npz"
    errors = []
    for path in (latest, prev):
        if not path.exists():
            continue
        try:
            carry = io.arrays_to_tree(template, io.load_npz(path), str(path))
        except io.RunFileError as err:
            errors.append(str(err))
            continue
        if path == prev:
            print(
                f"{errors[0] if errors else f'{latest} is missing'}: resuming from {prev}",
                file=sys.stderr,
            )
        return carry, int(np.asarray(carry.episode)[0]), path == latest
    if errors:
        both = " and ".join(p.name for p in (latest, prev) if p.exists())
        raise io.RunFileError(
            f"{'; '.join(errors)}: the training state in {run_dir} is lost ({both} "
            "damaged); its metrics files are intact. Train the same config into another --name"
        )
    return None


def _load_metrics(run_dir: Path, done: int):
    """The metrics of the first ``done`` episodes; ``None`` if every file was moved away.

    The metrics files are written before the checkpoint, so they may hold one chunk more.
    """

    def lost(first, last):
        print(
            f"{run_dir}: no metrics file holds episodes {first}..{last}; they keep NaN metrics",
            file=sys.stderr,
        )

    return metrics_log.load(run_dir, done, on_gap=lost)


def resume(
    run_dir: Path,
    progress: bool = True,
    stop_after_chunks: int | None = None,
    mesh=None,
    num_episodes: int | None = None,
):
    """Continue a run from its last checkpoint; returns ``(carry, metrics)``.

    Every process reads the run directory, so across hosts it must be on a shared
    filesystem. ``mesh`` may differ from the one the run started with.
    ``num_episodes`` extends the run (:func:`extended`).
    """
    run_dir = Path(run_dir)
    config, manifest = load_run(run_dir)
    config = extended(config, num_episodes)
    if num_episodes is not None and num_episodes != manifest["config"]["num_episodes"]:
        manifest["config"] = config.to_dict()
        manifest.pop("finished", None)
    sharding.check_seeds(manifest["num_seeds"], mesh)
    # Runs written before the manifest kept it computed all of a device's seeds per call.
    init_seeds, run_seeds = compiled_chunk(config, mesh, manifest.get("seeds_per_call"))
    loaded = _load_checkpoint(run_dir, config, manifest["num_seeds"])
    if loaded is not None:
        host_carry, done, latest_is_good = loaded
        metrics = _load_metrics(run_dir, done)
        carry = sharding.place(host_carry, mesh)
    else:  # killed before the first chunk finished: start over
        keys = family(config).seed_keys(manifest["base_seed"], manifest["num_seeds"])
        carry = init_seeds(keys)
        metrics, done, latest_is_good = None, 0, True
    manifest["placement"] = _placement(mesh)
    writer = sharding.is_writer()
    bar = Progress(config.num_episodes, done) if progress and writer else None
    return _train_loop(
        config,
        run_dir,
        carry,
        done,
        metrics,
        manifest,
        run_seeds,
        bar,
        stop_after_chunks,
        rotate=latest_is_good,
    )
