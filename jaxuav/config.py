"""Static environment configuration and the physical-parameter pytree.

Two kinds of numbers live here, and they are kept apart on purpose:

* :class:`EnvConfig` holds everything that sets an array shape or chooses a
  code path (counts, lattice, episode length, the model-reading switches of
  docs/model.md §6). It is a frozen, hashable dataclass and is passed to jitted
  functions as a static argument: changing it recompiles.
* :class:`EnvParams` holds every physical constant (positions, antennas,
  noise, powers, path loss). It is a ``flax.struct`` pytree, so a stack of
  params can be swept under ``jax.vmap`` in one compiled call.

Both are validated when built through :func:`make_params` /
:func:`default_params`; a bad value raises ``ValueError`` naming the field,
the value and the allowed range, never a NaN inside a jitted step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

MU_MODES = ("error_all", "strict")
BETA_CONVENTIONS = ("power", "literal")
PILOT_POWER_MODES = ("data", "max")
REWARD_MODES = ("team", "per_agent")
OBS_MODES = ("index", "features", "relative")
POWER_ACTION_SCOPES = ("all", "own_users")
START_MODES = ("corners", "random")
USER_MODES = ("fixed", "per_episode")
DROP_MODES = ("lattice", "uniform")


#: States, steps and counts are int32 inside the compiled programs.
INT32_MAX = 2**31 - 1
INT32_RANGE = f"an integer in [1, {INT32_MAX}]"


#: The largest service area side, metres (float32 distances and gains stay finite).
MAX_AREA_M = 1e6


def require(cond: bool, field: str, value, allowed: str) -> None:
    """Raise ``ValueError`` naming ``field``, ``value`` and the allowed range unless ``cond``."""
    if not cond:
        raise ValueError(f"{field}={value!r} is out of range: allowed {allowed}")


def require_choice(field: str, value, choices: Sequence[str]) -> None:
    require(value in choices, field, value, "one of " + ", ".join(repr(c) for c in choices))


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static sizes and model-reading switches (hashable; a jit static argument).

    Attributes:
      num_uavs: drones ``|A|`` (agents), ``>= 1``.
      num_users: ground users ``|G|``, ``>= 1``.
      num_pilots: orthogonal pilot sequences ``|W|``, ``>= 1`` and ``<= pilot_length``.
      num_power_levels: ``n`` non-zero power levels evenly spaced in
        ``[p_min_w, p_max_w]`` (docs/model.md §1.3); level 0 is "off" (A13). ``>= 2``.
      area_m: side of the square service area, metres (A1).
      lattice_spacing_m: drone lattice step Δ, metres; must divide ``area_m`` (A16).
      episode_length: steps per episode; the episode ends by truncation (docs/model.md §5).
      mu_mode: ``"error_all"`` (default, A6) or ``"strict"`` single-cell ZF.
      beta_convention: ``"power"`` (β = ζ d^-α, default) or ``"literal"`` (β = ζ d^-α/2, A3).
      pilot_power: ``"data"`` (ρ = p, default, A8) or ``"max"`` (ρ = p_max on active streams).
      reward_mode: ``"team"`` (default, every agent gets the network sum) or
        ``"per_agent"`` (streams of the users each drone serves).
      obs_mode: ``"index"`` (the paper's one-hot state as an int32 index),
        ``"features"`` (a compact float vector, see :func:`jaxuav.env.observation_size`)
        or ``"relative"`` (``"features"`` plus the offsets to every user and every other
        drone: a drone that sees where its users are, beyond the paper).
      power_action_scope: ``"all"`` (default) or ``"own_users"`` (power actions on
        users a drone does not serve are no-ops).
      start: ``"corners"`` (fixed distinct start points from params, A17) or
        ``"random"`` (each reset draws distinct lattice points from its key).
      users: ``"fixed"`` (default, the paper's: the drop of ``params.user_xy_m`` for the
        whole run) or ``"per_episode"`` (beyond the paper: every reset draws a new drop
        from its key, kept in the state; ``params.user_xy_m`` is then unused).
      drop: how a ``"per_episode"`` drop is drawn (:func:`jaxuav.drops.sample_drop`):
        ``"lattice"`` (distinct lattice points, as :func:`default_params` draws them) or
        ``"uniform"`` (independent and uniform in the area).
    """

    num_uavs: int = 2
    num_users: int = 2
    num_pilots: int = 2
    num_power_levels: int = 3
    area_m: float = 500.0
    lattice_spacing_m: float = 50.0
    episode_length: int = 2000
    mu_mode: str = "error_all"
    beta_convention: str = "power"
    pilot_power: str = "data"
    reward_mode: str = "team"
    obs_mode: str = "index"
    power_action_scope: str = "all"
    start: str = "corners"
    users: str = "fixed"
    drop: str = "lattice"

    def __post_init__(self):
        for name in ("num_uavs", "num_users", "num_pilots", "episode_length"):
            value = getattr(self, name)
            require(_is_int(value) and 1 <= value <= INT32_MAX, name, value, INT32_RANGE)
        n = self.num_power_levels
        require(_is_int(n) and n >= 2, "num_power_levels", n, "an integer >= 2")
        # Distances are squared in float32: past 1e6 m (a 1000 km cell) the gains of a
        # large area underflow and overflow into NaN rewards.
        require(
            math.isfinite(self.area_m) and 0 < self.area_m <= MAX_AREA_M,
            "area_m",
            self.area_m,
            f"a float in (0, {MAX_AREA_M:g}] metres",
        )
        spacing = self.lattice_spacing_m
        require(
            math.isfinite(spacing) and 0 < spacing <= self.area_m,
            "lattice_spacing_m",
            spacing,
            f"(0, area_m={self.area_m}]",
        )
        ratio = self.area_m / spacing
        require(
            abs(ratio - round(ratio)) < 1e-9,
            "lattice_spacing_m",
            spacing,
            f"a divisor of area_m={self.area_m} (area_m / spacing = {ratio:g} is not whole)",
        )
        require(
            self.num_states <= INT32_MAX,
            "lattice_spacing_m",
            spacing,
            f"a spacing whose one-hot state count cells·|G|·|W|·(n+1) = {self.num_states} "
            f"fits an int32 (<= {INT32_MAX})",
        )
        require_choice("mu_mode", self.mu_mode, MU_MODES)
        require_choice("beta_convention", self.beta_convention, BETA_CONVENTIONS)
        require_choice("pilot_power", self.pilot_power, PILOT_POWER_MODES)
        require_choice("reward_mode", self.reward_mode, REWARD_MODES)
        require_choice("obs_mode", self.obs_mode, OBS_MODES)
        require_choice("power_action_scope", self.power_action_scope, POWER_ACTION_SCOPES)
        require_choice("start", self.start, START_MODES)
        require_choice("users", self.users, USER_MODES)
        require_choice("drop", self.drop, DROP_MODES)
        if self.users == "per_episode" and self.drop == "lattice":
            require(
                self.num_users <= self.num_cells,
                "num_users",
                self.num_users,
                f"<= {self.num_cells} lattice points for users='per_episode', drop='lattice'",
            )
        if self.start == "random":
            require(
                self.num_uavs <= self.num_cells,
                "num_uavs",
                self.num_uavs,
                f"<= {self.num_cells} lattice points for start='random'",
            )

    @property
    def lattice_side(self) -> int:
        """Lattice points per side, ``area_m / lattice_spacing_m + 1`` (11 by default)."""
        return int(round(self.area_m / self.lattice_spacing_m)) + 1

    @property
    def num_cells(self) -> int:
        """Lattice points in the area, ``lattice_side ** 2`` (121 by default)."""
        return self.lattice_side**2

    @property
    def num_streams(self) -> int:
        """(user, pilot) pairs, ``num_users * num_pilots``."""
        return self.num_users * self.num_pilots

    @property
    def num_actions(self) -> int:
        """Actions per agent: 4 moves + inc/dec per (user, pilot), ``4 + 2|G||W|`` (A15)."""
        return 4 + 2 * self.num_streams

    @property
    def num_states(self) -> int:
        """Size of the paper's one-hot state, ``cells·|G|·|W|·(n+1)`` (1936 for 2/2/2, n=3)."""
        return self.num_cells * self.num_streams * (self.num_power_levels + 1)


def _is_int(value) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@struct.dataclass
class EnvParams:
    """Physical constants of the network (a pytree; sweep it under ``vmap``).

    Build it with :func:`make_params` or :func:`default_params`, which validate
    every field; constructing it directly skips validation (useful for
    ``vmap`` ``in_axes`` trees). Defaults are docs/model.md §3.1.

    Attributes:
      user_xy_m: ``[num_users, 2]`` ground-user positions, metres.
      uav_start_xy_m: ``[num_uavs, 2]`` drone start positions (lattice points), metres.
      height_m: drone height h, metres (100).
      num_antennas: antennas per drone M (100); float so that it can be swept.
      pilot_length: pilot length τ in symbols (10).
      noise_w: noise power σ², watts (1e-8, A25).
      p_min_w: lowest non-zero user power, watts (0.005).
      p_max_w: highest user power and per-user budget, watts (0.5).
      path_loss_exponent: α (2).
      gain_constant: ζ, the distance-independent gain factor (1, A26).
    """

    user_xy_m: jax.Array
    uav_start_xy_m: jax.Array
    height_m: jax.Array | float = 100.0
    num_antennas: jax.Array | float = 100.0
    pilot_length: jax.Array | float = 10.0
    noise_w: jax.Array | float = 1e-8
    p_min_w: jax.Array | float = 0.005
    p_max_w: jax.Array | float = 0.5
    path_loss_exponent: jax.Array | float = 2.0
    gain_constant: jax.Array | float = 1.0


SCALAR_FIELDS = (
    "height_m",
    "num_antennas",
    "pilot_length",
    "noise_w",
    "p_min_w",
    "p_max_w",
    "path_loss_exponent",
    "gain_constant",
)


def float_dtype():
    """The float dtype JAX uses now: float32, or float64 under ``JAX_ENABLE_X64=1``."""
    return jnp.result_type(float)


def corner_starts(cfg: EnvConfig) -> np.ndarray:
    """Fixed distinct start points ``[num_uavs, 2]`` m: corners first, then lattice order (A17)."""
    a = cfg.area_m
    corners = [(0.0, 0.0), (a, a), (0.0, a), (a, 0.0)]
    points = corners[: cfg.num_uavs]
    side = cfg.lattice_side
    for flat in range(cfg.num_cells):
        if len(points) >= cfg.num_uavs:
            break
        xy = ((flat % side) * cfg.lattice_spacing_m, (flat // side) * cfg.lattice_spacing_m)
        if xy not in points:
            points.append(xy)
    if len(points) < cfg.num_uavs:
        raise ValueError(
            f"num_uavs={cfg.num_uavs} is out of range: allowed <= {cfg.num_cells} lattice points"
        )
    return np.asarray(points, dtype=np.float64)


def random_lattice_users(cfg: EnvConfig, key: jax.Array) -> np.ndarray:
    """Users on distinct random lattice points from ``key`` (docs/model.md §5), ``[G, 2]`` m."""
    if cfg.num_users > cfg.num_cells:
        raise ValueError(
            f"num_users={cfg.num_users} is out of range: allowed <= {cfg.num_cells} lattice "
            "points when users are drawn on the lattice; pass user_xy_m explicitly"
        )
    flat = jax.random.choice(key, cfg.num_cells, (cfg.num_users,), replace=False)
    flat = np.asarray(flat)
    side = cfg.lattice_side
    return np.stack([flat % side, flat // side], axis=-1) * cfg.lattice_spacing_m


def make_params(cfg: EnvConfig, user_xy_m, uav_start_xy_m=None, **physical) -> EnvParams:
    """Build and validate :class:`EnvParams`.

    Args:
      cfg: the static configuration the params must fit.
      user_xy_m: ``[num_users, 2]`` user positions in metres, inside the area.
      uav_start_xy_m: ``[num_uavs, 2]`` drone start points on the lattice;
        default :func:`corner_starts`.
      **physical: any scalar field of :class:`EnvParams` (``num_antennas=10``, ...).

    Raises:
      ValueError: naming the field, its value and the allowed range.
    """
    unknown = set(physical) - set(SCALAR_FIELDS)
    if unknown:
        raise ValueError(f"unknown EnvParams fields {sorted(unknown)}; known: {SCALAR_FIELDS}")
    if uav_start_xy_m is None:
        uav_start_xy_m = corner_starts(cfg)
    dtype = float_dtype()
    defaults = {f.name: f.default for f in dataclasses.fields(EnvParams) if f.name in SCALAR_FIELDS}
    params = EnvParams(
        user_xy_m=jnp.asarray(user_xy_m, dtype),
        uav_start_xy_m=jnp.asarray(uav_start_xy_m, dtype),
        **{k: jnp.asarray(physical.get(k, v), dtype) for k, v in defaults.items()},
    )
    validate_params(params, cfg)
    return params


def default_params(cfg: EnvConfig, key: jax.Array, **physical) -> EnvParams:
    """docs/model.md §3 defaults, users on distinct random lattice points drawn from ``key``."""
    return make_params(cfg, random_lattice_users(cfg, key), **physical)


def validate_params(params: EnvParams, cfg: EnvConfig) -> None:
    """Check every field of concrete (possibly stacked) params against ``cfg``.

    Stacked params (a leading sweep axis on any field) are checked element-wise.

    Raises:
      ValueError: naming the field, the offending value and the allowed range.
    """
    users = np.asarray(params.user_xy_m)
    require(
        users.shape[-2:] == (cfg.num_users, 2),
        "user_xy_m.shape",
        users.shape,
        f"(..., num_users={cfg.num_users}, 2)",
    )
    _check_inside("user_xy_m", users, cfg.area_m)
    starts = np.asarray(params.uav_start_xy_m)
    require(
        starts.shape[-2:] == (cfg.num_uavs, 2),
        "uav_start_xy_m.shape",
        starts.shape,
        f"(..., num_uavs={cfg.num_uavs}, 2)",
    )
    _check_inside("uav_start_xy_m", starts, cfg.area_m)
    on_lattice = np.abs(starts / cfg.lattice_spacing_m - np.round(starts / cfg.lattice_spacing_m))
    require(
        bool(np.all(on_lattice < 1e-6)),
        "uav_start_xy_m",
        starts.tolist(),
        f"lattice points (multiples of lattice_spacing_m={cfg.lattice_spacing_m})",
    )
    _check_scalars({k: getattr(params, k) for k in SCALAR_FIELDS}, cfg)


def validate_physics(cfg: EnvConfig, **physical) -> None:
    """Check scalar :class:`EnvParams` overrides (``num_antennas=64``, ...) against ``cfg``.

    The checks of :func:`validate_params` on the scalar fields, with every field not given
    at its default; a trainer's config calls it before anything is built or written.

    Raises:
      ValueError: naming an unknown field, or the field, its value and the allowed range.
    """
    unknown = set(physical) - set(SCALAR_FIELDS)
    if unknown:
        raise ValueError(f"unknown EnvParams fields {sorted(unknown)}; known: {SCALAR_FIELDS}")
    defaults = {f.name: f.default for f in dataclasses.fields(EnvParams) if f.name in SCALAR_FIELDS}
    _check_scalars({**defaults, **physical}, cfg)


def _check_scalars(scalars: dict, cfg: EnvConfig) -> None:
    """The scalar fields' ranges (each a number or an array of a sweep's values)."""
    values = {k: np.asarray(v, np.float64) for k, v in scalars.items()}
    for name, v in values.items():
        require(bool(np.all(np.isfinite(v))), name, v.tolist(), "finite numbers")
    positive = ("height_m", "noise_w", "path_loss_exponent", "gain_constant")
    for name in positive:
        v = values[name]
        require(bool(np.all(v > 0)), name, v.tolist(), "> 0")
    tau = values["pilot_length"]
    require(
        bool(np.all((tau == np.round(tau)) & (tau >= 1))),
        "pilot_length",
        tau.tolist(),
        "an integer >= 1",
    )
    require(
        bool(np.all(tau >= cfg.num_pilots)),
        "num_pilots",
        cfg.num_pilots,
        f"<= pilot_length={tau.tolist()} (orthogonal pilots need |W| <= tau)",
    )
    m = values["num_antennas"]
    require(
        bool(np.all((m == np.round(m)) & (m > cfg.num_pilots) & (m <= INT32_MAX))),
        "num_antennas",
        m.tolist(),
        f"an integer in (num_pilots={cfg.num_pilots}, {INT32_MAX}] (ZF needs M > K_a)",
    )
    p_min, p_max = values["p_min_w"], values["p_max_w"]
    require(bool(np.all(p_min > 0)), "p_min_w", p_min.tolist(), "> 0")
    require(bool(np.all(p_min < p_max)), "p_max_w", p_max.tolist(), f"> p_min_w={p_min.tolist()}")


def _check_inside(field: str, xy: np.ndarray, area_m: float) -> None:
    require(
        bool(np.all(np.isfinite(xy) & (xy >= 0) & (xy <= area_m))),
        field,
        xy.tolist(),
        f"coordinates in [0, area_m={area_m}] m",
    )


def stack_params(params_list: Sequence[EnvParams]) -> EnvParams:
    """Stack params along a new leading axis, for ``jax.vmap(..., in_axes=(..., 0))`` sweeps."""
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *params_list)


def power_levels_w(params: EnvParams, cfg: EnvConfig) -> jax.Array:
    """Power of each level ``[n + 1]`` W: level 0 = off, then docs/model.md §1.3's even spacing."""
    return level_power_w(jnp.arange(cfg.num_power_levels + 1), params, cfg)


def level_power_w(level: jax.Array, params: EnvParams, cfg: EnvConfig) -> jax.Array:
    """Power in watts of integer levels (any shape): 0 for level 0, else the §1.3 spacing.

    Arithmetic rather than a table lookup, so it fuses with the surrounding step.
    """
    p_min = jnp.asarray(params.p_min_w)
    spacing = (jnp.asarray(params.p_max_w) - p_min) / (cfg.num_power_levels - 1)
    return jnp.where(level > 0, p_min + (level - 1).astype(p_min.dtype) * spacing, 0.0)
