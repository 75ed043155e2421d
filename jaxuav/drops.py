"""User drops drawn inside a compiled program: jittable, vmappable, one key per drop.

A *drop* is the ground position of every user, ``user_xy_m [num_users, 2]`` m. The paper
keeps one drop for a whole run (``EnvConfig(users="fixed")``, ``params.user_xy_m``);
with ``users="per_episode"`` every reset draws a new one with :func:`sample_drop`, so a
policy can be trained over drops and asked to serve drops it has never seen.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuav.config import EnvConfig, float_dtype


def sample_drop(key: jax.Array, cfg: EnvConfig) -> jax.Array:
    """One drop ``[num_users, 2]`` m drawn from ``key`` the way ``cfg.drop`` says.

    ``"lattice"``: users on distinct lattice points, uniformly without replacement (the
    draw :func:`jaxuav.config.random_lattice_users` makes on the host, here traceable;
    the same key gives the same points). ``"uniform"``: every user independently
    uniform in the square ``[0, area_m]²``.
    """
    dtype = float_dtype()
    if cfg.drop == "uniform":
        return jax.random.uniform(key, (cfg.num_users, 2), dtype, 0.0, cfg.area_m)
    flat = jax.random.choice(key, cfg.num_cells, (cfg.num_users,), replace=False)
    side = cfg.lattice_side
    cell = jnp.stack([flat % side, flat // side], axis=-1)
    return cell.astype(dtype) * jnp.asarray(cfg.lattice_spacing_m, dtype)


def sample_drops(key: jax.Array, cfg: EnvConfig, num_drops: int) -> jax.Array:
    """``num_drops`` independent drops ``[num_drops, num_users, 2]`` m from one key."""
    return jax.vmap(lambda k: sample_drop(k, cfg))(jax.random.split(key, num_drops))
