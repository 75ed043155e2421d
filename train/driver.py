"""Chunked running: one compiled chunk function, a checkpoint after every chunk, resume.

``run(config, run_dir, seeds)`` trains ``num_seeds`` seeds (a vmap axis) in
chunks of ``config.chunk_episodes`` episodes through **one** compiled program,
writing metrics and the full carry atomically after each chunk, with a progress
line on stderr. ``resume(run_dir)`` picks up at the last finished chunk; the
result is bit-identical to an uninterrupted run (tested with SIGKILL).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from train import io
from train.config import DQNConfig
from train.dqn import make_chunk, seed_keys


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


def _chunk_size(config: DQNConfig) -> int:
    chunk = min(config.chunk_episodes, config.num_episodes)
    if config.num_episodes % chunk:
        raise ValueError(
            f"chunk_episodes={config.chunk_episodes} is out of range: allowed a divisor of "
            f"num_episodes={config.num_episodes}, so that one compiled chunk serves the run"
        )
    return chunk


def compiled_chunk(config: DQNConfig):
    """``(init_seeds(keys) -> carry, chunk(carry) -> (carry, metrics))``, vmapped and jitted."""
    init, run = make_chunk(config)
    chunk = _chunk_size(config)
    jitted_init = jax.jit(jax.vmap(init))

    def init_seeds(keys):
        # Fresh buffers per leaf: jit may return target_params and params as one buffer,
        # which a donating call would then be handed twice.
        return jax.tree.map(jnp.copy, jitted_init(keys))

    # The carry is donated: each chunk updates weights, moments and memories in place.
    run_seeds = jax.jit(
        jax.vmap(lambda c, first: run(c, chunk, first), in_axes=(0, None)), donate_argnums=0
    )
    return init_seeds, run_seeds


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


def _train_loop(config, run_dir, carry, metrics, manifest, run_seeds, progress, stop_after):
    chunk = _chunk_size(config)
    done = int(np.asarray(carry.episode)[0])
    chunks_run = 0
    while done < config.num_episodes:
        if stop_after is not None and chunks_run >= stop_after:
            break
        carry, new = run_seeds(carry, jnp.int32(done))
        new = jax.tree.map(np.asarray, new)
        metrics = (
            new
            if metrics is None
            else {k: np.concatenate([metrics[k], new[k]], axis=1) for k in new}
        )
        done += chunk
        chunks_run += 1
        io.atomic_write_npz(run_dir / "metrics.npz", metrics)
        io.atomic_write_npz(run_dir / "checkpoint.npz", io.tree_to_arrays(carry))
        manifest["episodes_done"] = done
        io.atomic_write_json(run_dir / "manifest.json", manifest)
        if progress is not None:
            progress.update(done, float(np.mean(new["episode_reward"][:, -chunk:, 0])))
    if done >= config.num_episodes:
        params = jax.tree.map(np.asarray, carry.params)
        io.atomic_write_bytes(run_dir / "params.msgpack", flax.serialization.to_bytes(params))
        manifest["finished"] = True
        io.atomic_write_json(run_dir / "manifest.json", manifest)
    return carry, metrics


def run(
    config: DQNConfig,
    run_dir: Path,
    num_seeds: int,
    base_seed: int = 0,
    overwrite: bool = False,
    progress: bool = True,
    stop_after_chunks: int | None = None,
):
    """Train from scratch into a new ``run_dir``; returns ``(carry, metrics)``."""
    run_dir = io.create_run_dir(Path(run_dir), overwrite)
    manifest = write_manifest(run_dir, config, base_seed, num_seeds, episodes_done=0)
    init_seeds, run_seeds = compiled_chunk(config)
    carry = init_seeds(seed_keys(base_seed, num_seeds))
    bar = Progress(config.num_episodes) if progress else None
    return _train_loop(config, run_dir, carry, None, manifest, run_seeds, bar, stop_after_chunks)


def load_run(run_dir: Path) -> tuple[DQNConfig, dict]:
    manifest = json.loads((Path(run_dir) / "manifest.json").read_text())
    return DQNConfig.from_dict(manifest["config"]), manifest


def resume(run_dir: Path, progress: bool = True, stop_after_chunks: int | None = None):
    """Continue a run from its last checkpoint; returns ``(carry, metrics)``."""
    run_dir = Path(run_dir)
    config, manifest = load_run(run_dir)
    init_seeds, run_seeds = compiled_chunk(config)
    keys = seed_keys(manifest["base_seed"], manifest["num_seeds"])
    template = jax.eval_shape(init_seeds, keys)
    checkpoint = run_dir / "checkpoint.npz"
    if checkpoint.exists():
        carry = io.arrays_to_tree(template, io.load_npz(checkpoint))
        done = int(np.asarray(carry.episode)[0])
        # metrics.npz is written before checkpoint.npz, so it may hold one chunk more.
        metrics = {k: v[:, :done] for k, v in io.load_npz(run_dir / "metrics.npz").items()}
    else:  # killed before the first chunk finished: start over
        carry, metrics, done = init_seeds(keys), None, 0
    bar = Progress(config.num_episodes, done) if progress else None
    return _train_loop(config, run_dir, carry, metrics, manifest, run_seeds, bar, stop_after_chunks)
