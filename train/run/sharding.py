"""The seed axis placed across devices and hosts with ``jax.sharding``.

Seeds never talk to each other, so a run over ``S`` seeds on ``D`` devices keeps
its carry as global arrays whose leading (seed) axis is split ``S / D`` per device
by a ``NamedSharding(Mesh(devices, ("seeds",)), P("seeds"))``, and
:func:`per_device` runs the one unpartitioned compiled chunk on every device's
shard (dispatch is asynchronous, so the devices run at the same time). Every
seed's numbers are then bit-identical to the unsharded run (tested on two host
devices in a subprocess). A partitioned program (``jit`` with shardings, or
``shard_map``) was tried first: XLA compiles it as a 2-partition module whose
gradient step differs from the unsharded one in the last bits, so it is not used.

Across hosts, :func:`initialize` wraps ``jax.distributed.initialize``; the mesh
then spans every process's devices, each process computes only its own seeds,
and :func:`to_host` gathers whole arrays (one replicating program for a whole tree)
so process 0 can write the one run directory.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

SEED_AXIS = "seeds"


def initialize(coordinator_address: str, num_processes: int, process_id: int) -> None:
    """Join a multi-process run (call before anything touches a device).

    Args:
      coordinator_address: ``host:port`` of process 0, e.g. ``"127.0.0.1:12355"``.
      num_processes: processes in the run (>= 1).
      process_id: this process, in ``0 .. num_processes - 1``.
    """
    if num_processes < 1:
        raise ValueError(f"num_processes={num_processes} is out of range: allowed >= 1")
    if not 0 <= process_id < num_processes:
        raise ValueError(
            f"process_id={process_id} is out of range: allowed [0, {num_processes - 1}]"
        )
    host, _, port = coordinator_address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(
            f"coordinator_address={coordinator_address!r} is out of range: allowed 'host:port'"
        )
    jax.distributed.initialize(coordinator_address, num_processes, process_id)


def seed_mesh(devices: str | int | None) -> Mesh | None:
    """A one-axis mesh over ``"all"`` devices (every process's) or the first ``devices``.

    ``None`` means no sharding: the run stays on the default device, as before.
    """
    if devices is None:
        return None
    available = jax.devices()
    if devices == "all":
        chosen = available
    else:
        count = int(devices) if str(devices).isdigit() else 0
        if not 1 <= count <= len(available):
            raise ValueError(
                f"--devices {devices} is out of range: allowed 'all' or 1..{len(available)} "
                f"(the devices this run sees)"
            )
        chosen = available[:count]
    return Mesh(np.asarray(chosen), (SEED_AXIS,))


def check_seeds(num_seeds: int, mesh: Mesh | None) -> None:
    """Every device must hold the same number of seeds."""
    if mesh is not None and num_seeds % mesh.size:
        raise ValueError(
            f"seeds={num_seeds} is out of range: allowed a multiple of the {mesh.size} devices "
            f"the seed axis is sharded over"
        )


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh, the rest of each array kept whole."""
    return NamedSharding(mesh, P(SEED_AXIS))


def place(tree, mesh: Mesh | None):
    """Host arrays with a leading seed axis (the same on every process) as sharded arrays."""
    if mesh is None:
        return jax.tree.map(jax.numpy.asarray, tree)
    sharding = seed_sharding(mesh)

    def one(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(one, tree)


def to_host(tree):
    """Whole numpy arrays on every process (a gather when the run spans processes)."""
    if jax.process_count() == 1:
        return jax.tree.map(np.asarray, jax.device_get(tree))
    leaves, treedef = jax.tree.flatten(tree)
    if not all(_across_processes(x) for x in leaves):
        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    # One program gathers every leaf. process_allgather compiles one per leaf and waits
    # for each leaf's data before it compiles the next, so after a chunk it compiled
    # ~20 small programs while every core sat idle; this one compiles at the call,
    # while the chunk that makes its input still runs.
    replicated = [x.sharding.update(spec=P()) for x in leaves]
    gathered = jax.jit(_identity, out_shardings=replicated)(leaves)
    return jax.tree.unflatten(treedef, [np.asarray(x.addressable_data(0)) for x in gathered])


def _identity(x):
    return x  # module level, so that jit's cache finds the gather compiled before


def _across_processes(x) -> bool:
    """An array over several processes' devices (as :func:`place` and :func:`per_device`
    make them); ``process_allgather`` concatenates the others across processes."""
    return (
        isinstance(x, jax.Array)
        and isinstance(x.sharding, NamedSharding)
        and not x.is_fully_addressable
    )


def is_writer() -> bool:
    """Only process 0 writes the run directory."""
    return jax.process_index() == 0


def per_device(fn, mesh: Mesh, tree, *args):
    """``fn`` (a jitted function of a seed-batched tree) on each local device's seeds.

    Args:
      fn: maps a tree with leading seed axis (and ``args``, passed whole) to a tree
        whose leaves all have a leading seed axis.
      mesh: the seed mesh; ``tree``'s leaves are sharded over it by :func:`place`.
      tree: global arrays sharded by :func:`seed_sharding`.

    Returns:
      ``fn``'s output as global arrays with the same sharding.
    """
    target = seed_sharding(mesh)
    leaves, treedef = jax.tree.flatten(tree)
    by_device = [{s.device: _single_device(s) for s in leaf.addressable_shards} for leaf in leaves]
    devices = list(target.addressable_devices_indices_map((mesh.size,)))
    local_outputs = [
        fn(jax.tree.unflatten(treedef, [shards[d] for shards in by_device]), *args) for d in devices
    ]
    out_treedef = jax.tree.structure(local_outputs[0])
    per_leaf = zip(*(jax.tree.leaves(o) for o in local_outputs), strict=True)
    merged = []
    for shards in per_leaf:
        shape = (shards[0].shape[0] * mesh.size, *shards[0].shape[1:])
        merged.append(jax.make_array_from_single_device_arrays(shape, target, list(shards)))
    return jax.tree.unflatten(out_treedef, merged)


def _single_device(shard):
    """A shard's data as a single-device array.

    The shard of an array that a jitted op (``jnp.copy``) produced on a one-device mesh
    keeps the mesh's sharding, a shard of an array assembled from single-device arrays
    does not; ``fn`` would see two input types and compile a second program.
    """
    single = jax.sharding.SingleDeviceSharding(shard.device)
    return shard.data if shard.data.sharding == single else jax.device_put(shard.data, single)
