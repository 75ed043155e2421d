"""Uplink physics of massive-MIMO drone base stations: gains, association, eq. (4), rates, reward.

Every function is pure and unbatched (``vmap`` it), with shapes written as named
axes: ``G`` users, ``A`` drones, ``W`` pilots. Powers enter in watts and are
normalised by the noise power inside, so every product the kernel forms is a
dimensionless SNR of moderate size (``p β / σ² = 5000`` at 0.5 W and 100 m);
that keeps float32 well-conditioned (docs/model.md §1.6, §8).

Sources: Skidmore (seed paper) eqs. (3)-(5); Guan et al. 2020 for eq. (4),
reconstructed in docs/model.md §1.5 from the multicell ZF bound of Ngo, Larsson &
Marzetta 2013.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

from jaxuav.config import BETA_CONVENTIONS, MU_MODES, PILOT_POWER_MODES, EnvParams


def large_scale_gain(
    uav_xy_m: jax.Array,
    user_xy_m: jax.Array,
    height_m,
    path_loss_exponent,
    gain_constant,
    beta_convention: str = "power",
) -> jax.Array:
    """Large-scale power gain ``beta [G, A]`` between every user and drone.

    ``beta_ga = ζ d_ga^-α`` with the 3-D distance
    ``d_ga = sqrt(|q_a - u_g|² + h²)`` (docs/model.md §1.1-1.2, seed eq. (7) read as a
    power gain, ambiguity A3). ``beta_convention="literal"`` gives
    ``ζ d^(-α/2)`` instead.

    Args:
      uav_xy_m: ``[A, 2]`` drone ground-plane positions, metres.
      user_xy_m: ``[G, 2]`` user positions, metres.
      height_m: drone height h, metres (scalar).
      path_loss_exponent: α (scalar).
      gain_constant: ζ (scalar).
      beta_convention: ``"power"`` or ``"literal"``.

    Returns:
      ``[G, A]`` dimensionless power gains.
    """
    chex.assert_rank([uav_xy_m, user_xy_m], 2)
    chex.assert_shape(uav_xy_m, (None, 2))
    chex.assert_shape(user_xy_m, (None, 2))
    if beta_convention not in BETA_CONVENTIONS:
        raise ValueError(f"beta_convention={beta_convention!r}: allowed {BETA_CONVENTIONS}")
    # x and y separately: a reduction over a trailing axis of size 2 would not fuse.
    dx_m = user_xy_m[:, None, 0] - uav_xy_m[None, :, 0]
    dy_m = user_xy_m[:, None, 1] - uav_xy_m[None, :, 1]
    dist_sq_m2 = dx_m**2 + dy_m**2 + jnp.asarray(height_m) ** 2
    exponent = path_loss_exponent / 2 if beta_convention == "power" else path_loss_exponent / 4
    # exp(-k log d²) rather than pow: the same value for d² > 0, and much cheaper on CPU.
    return gain_constant * jnp.exp(-exponent * jnp.log(dist_sq_m2))


def gains(
    uav_xy_m: jax.Array, user_xy_m: jax.Array, params: EnvParams, beta_convention: str = "power"
) -> jax.Array:
    """:func:`large_scale_gain` ``beta [G, A]`` with the height and path loss of ``params``.

    The one place that unpacks ``params`` for the gains: the environment, :func:`sinr`,
    the optima and the Monte-Carlo genie all call it.
    """
    return large_scale_gain(
        uav_xy_m,
        user_xy_m,
        params.height_m,
        params.path_loss_exponent,
        params.gain_constant,
        beta_convention,
    )


def associate(beta: jax.Array) -> jax.Array:
    """Serving drone of every user, ``a(g) = argmax_a beta_ga`` ``[G]`` int32 (docs/model.md §1.4).

    Best SISO SNR; with a common ζ and h this is the nearest drone. Ties go to
    the lowest drone index.
    """
    chex.assert_rank(beta, 2)
    return jnp.argmax(beta, axis=1).astype(jnp.int32)


def apply_power_budget(power_w: jax.Array, p_max_w) -> jax.Array:
    """Scale each user's row so that ``Σ_w p_gw <= p_max`` (docs/model.md §2, ambiguity A11).

    Rows within budget are unchanged; a row over it is scaled in proportion.

    Args:
      power_w: ``[G, W]`` requested powers, watts.
      p_max_w: per-user budget, watts (scalar).
    """
    chex.assert_rank(power_w, 2)
    total_w = unrolled_sum(power_w, axis=1)[:, None]
    scale = jnp.where(total_w > p_max_w, p_max_w / jnp.maximum(total_w, p_max_w), 1.0)
    return power_w * scale


def sinr_from_gains(
    beta: jax.Array,
    association: jax.Array,
    power_w: jax.Array,
    pilot_power_w: jax.Array,
    noise_w,
    num_antennas,
    pilot_length,
    mu_mode: str = "error_all",
    implementation: str = "auto",
) -> jax.Array:
    """Per-stream uplink SINR ``gamma [G, W]`` of ZF with MMSE estimates (seed eq. (4)).

    The vectorised form of docs/model.md §1.6, with ``a = a(g)``::

        γ_gw = (M-K_a) τ ρ_gw β_ga² p_gw
               / ( (1 + τE_wa) (1 + Σ_g'w' μ_g'w'a p_g'w') + (M-K_a) τ Σ_{g'≠g} ρ_g'w β_g'a² p_g'w )

    where ``E_wa = Σ_g ρ_gw β_ga`` is the received pilot power on ``w`` at ``a``
    (A7), ``K_a`` the number of distinct active pilots decoded at ``a`` (A9)
    and ``μ`` the MMSE estimation-error variance (A6). Powers are normalised
    by ``σ²``; ``μ p`` uses the cancellation-free form
    ``β p (1 + τ(E - ρβ)) / (1 + τE)`` and the co-pilot sums exclude ``g``
    explicitly, so nothing is computed as a difference of large numbers.

    Args:
      beta: ``[G, A]`` large-scale power gains.
      association: ``[G]`` int32 serving drone of each user.
      power_w: ``[G, W]`` data power, watts; ``0`` means the stream is inactive.
      pilot_power_w: ``[G, W]`` pilot power, watts (ignored where ``power_w == 0``).
      noise_w: noise power σ², watts.
      num_antennas: M, antennas per drone (must exceed the number of pilots).
      pilot_length: τ, pilot symbols.
      mu_mode: ``"error_all"`` (every stream's estimated part is suppressed at
        every drone) or ``"strict"`` (only on pilots the drone itself decodes).
      implementation: ``"vectorized"`` (docs/model.md §1.6 on dense ``[G, W, A]``
        arrays), ``"unrolled"`` (the same sums written out over the static
        user, pilot and drone indices, so that under ``vmap`` every term is
        one array over the batch and XLA fuses the whole kernel into one
        loop; about 5x faster for the paper's sizes on CPU) or ``"auto"``
        (unrolled while ``G² W A <= 512``). Both give the same numbers up to
        float rounding (tested).

    Returns:
      ``[G, W]`` SINR, linear; exactly 0 on inactive streams.

    Raises:
      ValueError: if a concrete ``power_w`` or ``pilot_power_w`` has a negative or NaN
        entry. Under ``jit`` or ``vmap`` the powers are traced and not checked: a NaN
        power then makes SINRs NaN and a negative one makes them meaningless (even
        negative). The environment's powers are levels clipped to ``[0, p_max]``.
    """
    _require_power(power_w, "power_w")
    _require_power(pilot_power_w, "pilot_power_w")
    chex.assert_rank([beta, association, power_w, pilot_power_w], [2, 1, 2, 2])
    num_users, num_uavs = beta.shape
    chex.assert_shape(association, (num_users,))
    chex.assert_shape([power_w, pilot_power_w], (num_users, None))
    if mu_mode not in MU_MODES:
        raise ValueError(f"mu_mode={mu_mode!r}: allowed {MU_MODES}")
    if implementation not in SINR_IMPLEMENTATIONS:
        raise ValueError(f"implementation={implementation!r}: allowed {SINR_IMPLEMENTATIONS}")
    if implementation == "auto":
        size = num_users**2 * power_w.shape[1] * num_uavs
        implementation = "unrolled" if size <= UNROLL_LIMIT else "vectorized"
    kernel = _sinr_unrolled if implementation == "unrolled" else _sinr_vectorized
    return kernel(
        beta, association, power_w, pilot_power_w, noise_w, num_antennas, pilot_length, mu_mode
    )


def _require_power(power_w, name: str) -> None:
    """``ValueError`` naming ``name`` if a concrete power has a negative or NaN entry."""
    if isinstance(power_w, jax.core.Tracer):
        return  # traced: a value check would need a host round trip (see sinr_from_gains)
    values = np.asarray(power_w)
    if not np.all(values >= 0):  # NaN fails it too
        bad = values[~(values >= 0)].ravel()[0]
        raise ValueError(f"{name} has the entry {bad}: allowed watts >= 0 (0: inactive stream)")


SINR_IMPLEMENTATIONS = ("auto", "unrolled", "vectorized")
UNROLL_LIMIT = 512


def _sinr_vectorized(
    beta, association, power_w, pilot_power_w, noise_w, num_antennas, pilot_length, mu_mode
):
    """docs/model.md §1.6 on dense ``[G, W, A]`` arrays (see :func:`sinr_from_gains`)."""
    num_users, num_uavs = beta.shape
    active = power_w > 0
    tau = jnp.asarray(pilot_length, beta.dtype)
    # [G, W, A] noise-normalised received data and pilot SNRs.
    data_snr = power_w[:, :, None] * beta[:, None, :] / noise_w
    pilot_snr = jnp.where(active, pilot_power_w, 0.0)[:, :, None] * beta[:, None, :] / noise_w

    # Broadcast-multiply-sums rather than einsums: batched dot_generals over 2x2
    # operands would each be a separate, unfused kernel call.
    pilot_total = jnp.sum(pilot_snr, axis=0)  # E [W, A]
    pilot_others = _sum_over_other_users(pilot_snr)  # E - ρβ [G, W, A], without cancellation
    estimate_denominator = 1.0 + tau * pilot_total  # [W, A]

    serving = association[:, None] == jnp.arange(num_uavs)  # [G, A]
    used_at = jnp.any(active[:, :, None] & serving[:, None, :], axis=0)  # W_a [W, A]
    num_active_pilots = jnp.sum(used_at, axis=0).astype(beta.dtype)  # K [A]

    residual = data_snr * (1.0 + tau * pilot_others) / estimate_denominator[None]  # μ p
    if mu_mode == "strict":
        residual = jnp.where(used_at[None], residual, data_snr)
    interference_plus_noise = 1.0 + jnp.sum(residual, axis=(0, 1))  # N [A]

    coherent = pilot_snr * data_snr  # ρβ·pβ [G, W, A]
    stream_serving = serving[:, None, :]  # [G, 1, A]

    def at_serving(x):  # broadcastable to [G, W, A] -> [G, W] at a(g)
        return jnp.sum(jnp.where(stream_serving, x, 0.0), axis=-1)

    array_gain = (num_antennas - at_serving(num_active_pilots)) * tau  # (M - K_a(g)) τ
    signal = array_gain * at_serving(coherent)
    contamination = array_gain * at_serving(_sum_over_other_users(coherent))
    denominator = (
        at_serving(estimate_denominator) * at_serving(interference_plus_noise) + contamination
    )
    return jnp.where(active, signal / denominator, 0.0)


def _sinr_unrolled(
    beta, association, power_w, pilot_power_w, noise_w, num_antennas, pilot_length, mu_mode
):
    """The sums of :func:`_sinr_vectorized` written out over static indices.

    Every Python-level entry below is a scalar per environment, so under
    ``vmap`` it is one vector over the batch. Sums over "other users" add the
    other terms directly, as in the vectorised form, so no large numbers cancel.
    """
    num_users, num_uavs = beta.shape
    num_pilots = power_w.shape[1]
    users, pilots, uavs = range(num_users), range(num_pilots), range(num_uavs)
    tau = jnp.asarray(pilot_length, beta.dtype)
    serving = [[association[g] == a for a in uavs] for g in users]
    active = [[power_w[g, w] > 0 for w in pilots] for g in users]
    data_snr = [
        [[power_w[g, w] * beta[g, a] / noise_w for a in uavs] for w in pilots] for g in users
    ]
    pilot_w = jnp.where(power_w > 0, pilot_power_w, 0.0)
    pilot_snr = [
        [[pilot_w[g, w] * beta[g, a] / noise_w for a in uavs] for w in pilots] for g in users
    ]
    coherent = [
        [[pilot_snr[g][w][a] * data_snr[g][w][a] for a in uavs] for w in pilots] for g in users
    ]

    def over_others(x, g, w, a):
        return sum((x[h][w][a] for h in users if h != g), jnp.zeros((), beta.dtype))

    def at_serving(g, per_uav):
        return sum(
            (jnp.where(serving[g][a], per_uav[a], 0.0) for a in uavs), jnp.zeros((), beta.dtype)
        )

    estimate_denominator = [
        [1.0 + tau * sum(pilot_snr[g][w][a] for g in users) for a in uavs] for w in pilots
    ]
    used_at = [[_any([active[g][w] & serving[g][a] for g in users]) for a in uavs] for w in pilots]
    num_active_pilots = [sum(used_at[w][a].astype(beta.dtype) for w in pilots) for a in uavs]
    interference_plus_noise = []
    for a in uavs:
        total = jnp.ones((), beta.dtype)
        for g in users:
            for w in pilots:
                residual = (
                    data_snr[g][w][a]
                    * (1.0 + tau * over_others(pilot_snr, g, w, a))
                    / estimate_denominator[w][a]
                )
                if mu_mode == "strict":
                    residual = jnp.where(used_at[w][a], residual, data_snr[g][w][a])
                total = total + residual
        interference_plus_noise.append(total)

    rows = []
    for g in users:
        array_gain = (num_antennas - at_serving(g, num_active_pilots)) * tau
        noise_term = at_serving(g, interference_plus_noise)
        row = []
        for w in pilots:
            signal = array_gain * at_serving(g, coherent[g][w])
            contamination = array_gain * at_serving(
                g, [over_others(coherent, g, w, a) for a in uavs]
            )
            denominator = at_serving(g, estimate_denominator[w]) * noise_term + contamination
            row.append(jnp.where(active[g][w], signal / denominator, 0.0))
        rows.append(jnp.stack(row))
    return jnp.stack(rows)


def unrolled_sum(x: jax.Array, axis: int) -> jax.Array:
    """``jnp.sum(x, axis)`` as a chain of adds over a small static axis.

    Under ``vmap`` a reduction over a trailing axis of size 2-6 is its own slow
    kernel on CPU; written out, the adds fuse with their neighbours.
    """
    parts = [jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis])]
    return sum(parts[1:], parts[0])


def _any(flags):
    out = flags[0]
    for flag in flags[1:]:
        out = out | flag
    return out


def _sum_over_other_users(x: jax.Array) -> jax.Array:
    """``out[g] = Σ_{g' ≠ g} x[g']`` over the leading user axis, summed directly (no E - x)."""
    num_users = x.shape[0]
    others = ~jnp.eye(num_users, dtype=bool).reshape((num_users, num_users) + (1,) * (x.ndim - 1))
    return jnp.sum(jnp.where(others, x[None], 0.0), axis=1)


def spectral_efficiency(gamma: jax.Array) -> jax.Array:
    """``SE = log2(1 + γ)`` bit/s/Hz, element-wise (seed eq. (3) with B = 1 Hz)."""
    return jnp.log1p(gamma) / jnp.log(2.0).astype(gamma.dtype)


def stream_reward(gamma: jax.Array, power_w: jax.Array, p_max_w) -> jax.Array:
    """Per-stream reward ``R_gw = SE_gw · p_gw / p_max`` ``[G, W]`` (eq. (5), docs/model.md §2)."""
    chex.assert_equal_shape([gamma, power_w])
    return spectral_efficiency(gamma) * power_w / p_max_w


def pilot_power(power_w: jax.Array, p_max_w, mode: str = "data") -> jax.Array:
    """Pilot power ``[G, W]`` W: equal to the data power (A8 default) or ``p_max`` (``"max"``)."""
    if mode not in PILOT_POWER_MODES:
        raise ValueError(f"pilot_power={mode!r}: allowed {PILOT_POWER_MODES}")
    if mode == "data":
        return power_w
    return jnp.where(power_w > 0, jnp.asarray(p_max_w, power_w.dtype), 0.0)


def sinr(
    uav_xy_m: jax.Array,
    user_xy_m: jax.Array,
    power_w: jax.Array,
    params: EnvParams,
    *,
    mu_mode: str = "error_all",
    beta_convention: str = "power",
    pilot_power_mode: str = "data",
) -> jax.Array:
    """Eq. (4) SINR ``[G, W]`` from positions and powers, usable on its own.

    Associates every user to its best-SNR drone, then calls
    :func:`sinr_from_gains`. The powers are used as given: apply
    :func:`apply_power_budget` first if the requested powers may exceed
    ``p_max`` per user (the environment does).

    Args:
      uav_xy_m: ``[A, 2]`` drone positions, metres (height from ``params``).
      user_xy_m: ``[G, 2]`` user positions, metres.
      power_w: ``[G, W]`` data power per (user, pilot), watts.
      params: physical constants (:class:`jaxuav.EnvParams`).
      mu_mode, beta_convention, pilot_power_mode: the model-reading switches
        of :class:`jaxuav.EnvConfig`; defaults are docs/model.md's readings.
    """
    beta = gains(uav_xy_m, user_xy_m, params, beta_convention)
    return sinr_from_gains(
        beta,
        associate(beta),
        power_w,
        pilot_power(power_w, params.p_max_w, pilot_power_mode),
        params.noise_w,
        params.num_antennas,
        params.pilot_length,
        mu_mode,
    )
