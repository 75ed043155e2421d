"""Monte-Carlo check of eq. (4): Rayleigh channels, MMSE estimates from pilots, true ZF.

The closed form of :func:`jaxuav.sinr` is the "use-and-then-forget" lower bound
of Ngo, Larsson & Marzetta 2013; a genie that knows each instantaneous SINR
after MMSE estimation and zero-forcing gets ``E[log2(1 + SINR)]``, which must be
somewhat higher (docs/model.md §1.8, §7.5).

One draw, per drone ``a``:

* channels ``h_ga ~ CN(0, β_ga I_M)`` for every user;
* de-spread pilot observation per pilot ``w``:
  ``y_wa = Σ_{g on w} sqrt(τ ρ_gw) h_ga + n``, ``n ~ CN(0, I_M)`` (powers are
  noise-normalised), so every co-pilot channel estimate is a multiple of ``y_wa``;
* ZF over the observations of the pilots the drone decodes (``zf="own"``, the
  strict reading) or of every used pilot (``zf="all"``);
* instantaneous SINR of stream ``(g, w)`` at its serving drone with the ZF
  vector ``v`` of pilot ``w``: ``p_gw |vᴴ h_ga|² / (Σ_other p |vᴴ h|² + ‖v‖²)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuav import physics
from jaxuav.config import EnvParams


def genie_spectral_efficiency(
    key: jax.Array,
    uav_xy_m: jax.Array,
    user_xy_m: jax.Array,
    power_w: jax.Array,
    params: EnvParams,
    num_draws: int = 2000,
    zf: str = "own",
    beta_convention: str = "power",
) -> jax.Array:
    """Mean instantaneous SE ``[G, W]`` over ``num_draws`` Rayleigh draws (0 where off).

    Pilot power equals data power (docs/model.md A8); ``beta_convention`` is
    :class:`jaxuav.EnvConfig`'s. ``params.num_antennas`` must be a
    concrete number (it sets the array size).
    """
    if zf not in ("own", "all"):
        raise ValueError(f"zf={zf!r} is out of range: allowed 'own' or 'all'")
    num_antennas = int(params.num_antennas)
    tau = float(params.pilot_length)
    beta = physics.gains(uav_xy_m, user_xy_m, params, beta_convention)
    association = physics.associate(beta)
    num_users, num_uavs = beta.shape
    num_pilots = power_w.shape[1]
    p = power_w / params.noise_w  # noise-normalised, also the pilot power
    active = power_w > 0
    serving = association[:, None] == jnp.arange(num_uavs)  # [G, A]
    decoded = jnp.any(active[:, :, None] & serving[:, None, :], axis=0)  # [W, A]
    used = jnp.any(active, axis=0)  # [W]

    def one_draw(key):
        k_h, k_n = jax.random.split(key)
        shape = (num_users, num_uavs, num_antennas)
        h = jnp.sqrt(beta[:, :, None] / 2) * (
            jax.random.normal(k_h, shape)
            + 1j * jax.random.normal(jax.random.fold_in(k_h, 1), shape)
        )
        n_shape = (num_pilots, num_uavs, num_antennas)
        noise = (
            jax.random.normal(k_n, n_shape)
            + 1j * jax.random.normal(jax.random.fold_in(k_n, 1), n_shape)
        ) / jnp.sqrt(2.0)
        amplitude = jnp.sqrt(tau * p)  # [G, W]
        y = jnp.einsum("gw,gam->wam", amplitude, h) + noise  # [W, A, M]

        def per_drone(a):
            keep = decoded[:, a] if zf == "own" else used  # pilots in the ZF system
            # Pilots outside the ZF system get a zero column and a unit diagonal in the
            # Gram matrix, so the shapes stay static and their ZF vectors are zero.
            Y = jnp.where(keep[:, None], y[:, a, :], 0.0).T  # [M, W]
            gram = Y.conj().T @ Y + jnp.diag(jnp.where(keep, 0.0, 1.0))
            V = Y @ jnp.linalg.inv(gram)  # ZF vectors, column w for pilot w
            gains = jnp.abs(jnp.einsum("mw,gm->gw", V.conj(), h[:, a, :])) ** 2  # [G', W]
            norms = jnp.sum(jnp.abs(V) ** 2, axis=0)  # [W]
            # Power from every stream (g', w') into the combiner of pilot w.
            received = jnp.einsum("hv,hw->w", p, gains)  # Σ_{g',w'} p_{g'w'} |v_wᴴ h_g'|²
            own = gains * p  # [G, W]: stream (g, w) through combiner w
            sinr = own / (received[None, :] - own + norms[None, :])
            return sinr

        sinr_all = jax.vmap(per_drone)(jnp.arange(num_uavs))  # [A, G, W]
        sinr_serving = jnp.take_along_axis(sinr_all, association[None, :, None], axis=0)[0]
        return jnp.where(active, jnp.log2(1.0 + sinr_serving), 0.0)

    keys = jax.random.split(key, num_draws)
    return jnp.mean(jax.lax.map(one_draw, keys, batch_size=min(num_draws, 250)), axis=0)


def closed_form_spectral_efficiency(uav_xy_m, user_xy_m, power_w, params, mu_mode="strict"):
    """Eq. (4) SE ``[G, W]`` for the same inputs (pilot power = data power)."""
    gamma = physics.sinr(uav_xy_m, user_xy_m, power_w, params, mu_mode=mu_mode)
    return physics.spectral_efficiency(gamma)
