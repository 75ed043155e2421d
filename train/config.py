"""DQN hyperparameters (paper Table II defaults), presets and their validation."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

import jaxuav
from jaxuav.config import INT32_MAX, INT32_RANGE, require, require_choice

EPS_SCHEDULES = ("exponential", "linear")
TARGET_UPDATE_UNITS = ("episodes", "steps")
OPTIMIZERS = ("adam", "adam_dense", "sparse_adam")
LEARNERS = ("iql", "vdn")  # train.algos.team
LOSSES = ("squared", "huber")
SHAPING_POTENTIALS = ("coverage", "matching")  # train.algos.shaping
POTENTIALS = SHAPING_POTENTIALS
#: The most one-to-one assignments the matching potential enumerates (a static table).
MAX_ASSIGNMENTS = 100_000
FLOAT32_MAX = float(np.finfo(np.float32).max)


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """One training run. Defaults are the paper's (seed Table II, docs/model.md §5).

    Attributes:
      env: the static environment configuration (2 drones, 2 users, 2 pilots, n = 3).
      physics: overrides of :class:`jaxuav.EnvParams` scalar fields, as sorted ``(name,
        value)`` pairs (a dict is accepted): ``{"num_antennas": 64}``, ``{"noise_w": 1e-9}``.
        Empty (the default) is docs/model.md §3.1 (M = 100, A27). Checked by
        :func:`jaxuav.validate_physics`; values equal to the default are dropped, so that
        equal physics compare equal.
      users_seed: seed of the user drop on the lattice (users are fixed for a run).
      num_episodes: episodes per seed (50 000).
      hidden_size: units of the single ReLU hidden layer (500).
      buffer_size: replay memory per agent (1000).
      batch_size: minibatch (10); learning starts once the memory holds a batch.
      learning_rate: Adam step size (1e-4).
      discount: γ (0.99); the target bootstraps through time-limit truncation.
      eps_start, eps_end, eps_decay: ε_n = end + (start - end) exp(-decay · n) over
        global steps n (eq. (2)); ``eps_schedule="linear"`` uses
        max(end, start - decay · n) instead.
      target_update_every: hard copy of the online to the target network every this
        many ``target_update_unit`` (60 episodes).
      optimizer: ``"adam"`` (the paper's Adam, computed lazily and exactly on the
        one-hot layer), ``"adam_dense"`` (the same algorithm as ``optax.adam`` over
        every weight, the reference) or ``"sparse_adam"`` (opt-in, a different
        algorithm: only the first-layer rows in the minibatch are updated, like
        PyTorch's SparseAdam).
      chunk_episodes: episodes per compiled chunk; a checkpoint follows every chunk.
      train_every: environment steps per gradient step, ``K`` (1). The paper: "after the
        agent takes a certain number of actions, it updates" (docs/model.md §6, A33).
        Learning starts at the step that fills the memory to a batch and then takes one
        Adam step every ``K`` environment steps; 1 is a step on every environment step.

    Learner options beyond the paper, each off by default (the paper's learner is
    bit-identical with them off; docs/study.md measures what they do):

    Attributes:
      double_dqn: Double DQN targets (van Hasselt et al. 2016): the online network
        picks ``argmax_a' Q(s', a')`` and the target network evaluates it.
      n_step: n-step returns (1 = the paper's one-step target). The return sums at
        most ``n_step`` rewards and never crosses an episode boundary: an episode's
        last transition bootstraps from its ``info["final_observation"]`` with
        ``γ^m``, ``m`` the rewards summed (docs/model.md §5).
      loss: ``"squared"`` (the paper's mean squared TD error) or ``"huber"``
        (``optax.huber_loss`` with ``huber_delta``: quadratic within δ of the
        target, linear beyond; ½ of the squared loss's scale inside).
      huber_delta: δ of the Huber loss (> 0), used when ``loss="huber"``.
      target_tau: Polyak factor of the target update, in (0, 1]: every
        ``target_update_every`` units the target becomes ``τ·online + (1 - τ)·target``;
        1 is the paper's hard copy.
      learner: ``"iql"`` (independent learners, each drone on its own reward: the
        paper's) or ``"vdn"`` (value decomposition: ``Σ_i Q_i`` trained on the team
        reward with one TD target per joint transition; :mod:`train.algos.team`).
      exploring_starts: train from random distinct drone start points on the
        lattice (the env's ``start="random"``) while ``train.evaluate``, the
        references and the saved config keep ``env.start``: the learner sees every
        region of the area instead of the paths from the fixed corners.
      shaping_weight: ``w ≥ 0`` of a potential-based shaping term (Ng et al. 1999) added
        to every stored reward: ``γ Φ(s') − Φ(s)`` with ``Φ = −w · mean over users of
        the distance to the nearest drone / area side`` (docs/model.md B3). It leaves the
        optimal policies unchanged and pays each step towards the users at once. 0 (the
        paper's reward) adds nothing; the reported rewards never include it.
      shaping_potential: ``"coverage"`` (the potential above) or ``"matching"``
        (``Φ = −w · min over one-to-one drone-user assignments of the mean distance /
        area side``, which pulls every drone towards a user of its own; at most
        100 000 assignments).
      team_spirit: ``τ`` in [0, 1], independent learners only: each drone stores
        ``(1 - τ) r_i + τ r_team / |A|``, its own reward mixed with an equal share of the
        team's (:mod:`train.algos.team`). 0 (the default) is the drone's own reward; a value
        between lets a selfish drone see what it costs the others, and an idle drone
        what it could add.
      dueling: a dueling Q-network (Wang et al. 2016): a state value and per-action
        advantages on the hidden layer, ``Q = V + A - mean A`` (float observations
        only, ``obs_mode="features"`` or ``"relative"``). The advantages are an output
        of their own, so differences between actions that are small against the
        state's value (a lattice step against a power switch) are fitted directly.
    """

    env: jaxuav.EnvConfig = jaxuav.EnvConfig()
    physics: tuple = ()
    users_seed: int = 0
    num_episodes: int = 50_000
    hidden_size: int = 500
    buffer_size: int = 1000
    batch_size: int = 10
    learning_rate: float = 1e-4
    discount: float = 0.99
    eps_start: float = 0.9
    eps_end: float = 0.001
    eps_decay: float = 4e-8
    eps_schedule: str = "exponential"
    target_update_every: int = 60
    target_update_unit: str = "episodes"
    optimizer: str = "adam"
    chunk_episodes: int = 100
    train_every: int = 1
    double_dqn: bool = False
    n_step: int = 1
    loss: str = "squared"
    huber_delta: float = 1.0
    target_tau: float = 1.0
    exploring_starts: bool = False
    learner: str = "iql"
    shaping_weight: float = 0.0
    shaping_potential: str = "coverage"
    team_spirit: float = 0.0
    dueling: bool = False

    def __post_init__(self):
        if isinstance(self.env, dict):
            object.__setattr__(self, "env", jaxuav.EnvConfig(**self.env))
        object.__setattr__(self, "physics", _physics_pairs(self.physics))
        for check in (_check_sizes, _check_schedule, _check_options):
            check(self)

    @property
    def steps_per_episode(self) -> int:
        return self.env.episode_length

    @property
    def total_steps(self) -> int:
        return self.num_episodes * self.env.episode_length

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def physical(self) -> dict[str, float]:
        """:attr:`physics` as keyword arguments of :func:`jaxuav.make_params`."""
        return dict(self.physics)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DQNConfig:
        d = dict(d)
        d["env"] = jaxuav.EnvConfig(**d["env"])
        if "num_antennas" in d:  # a manifest written before physics held M
            d["physics"] = {**dict(d.get("physics", ())), "num_antennas": d.pop("num_antennas")}
        return cls(**d)


ENV_PARAM_DEFAULTS = {
    f.name: f.default
    for f in dataclasses.fields(jaxuav.EnvParams)
    if f.name in jaxuav.config.SCALAR_FIELDS
}


def _physics_pairs(physics) -> tuple:
    """``physics`` as sorted ``(name, float)`` pairs without the defaults' values."""
    items = physics.items() if isinstance(physics, dict) else physics
    try:
        pairs = {str(name): value for name, value in items}
    except (TypeError, ValueError):
        raise ValueError(
            f"physics={physics!r} is out of range: allowed (name, value) pairs or a dict of "
            f"jaxuav.EnvParams fields {jaxuav.config.SCALAR_FIELDS}"
        ) from None
    for name, value in pairs.items():
        require(
            isinstance(value, int | float) and not isinstance(value, bool), name, value, "a number"
        )
    return tuple(
        sorted((k, float(v)) for k, v in pairs.items() if ENV_PARAM_DEFAULTS.get(k) != float(v))
    )


def _check_sizes(cfg: DQNConfig) -> None:
    """Counts, memory and batch, and the int32 global step."""
    names = ("num_episodes", "hidden_size", "buffer_size", "batch_size", "chunk_episodes")
    for name in (*names, "train_every"):
        v = getattr(cfg, name)
        require(isinstance(v, int) and 1 <= v <= INT32_MAX, name, v, INT32_RANGE)
    require(
        cfg.total_steps <= INT32_MAX,
        "num_episodes",
        cfg.num_episodes,
        f"a count with num_episodes x episode_length={cfg.env.episode_length} <= "
        f"{INT32_MAX} (the global step is int32)",
    )
    require(
        cfg.batch_size <= cfg.buffer_size,
        "batch_size",
        cfg.batch_size,
        f"<= buffer_size={cfg.buffer_size}",
    )
    require(
        isinstance(cfg.target_update_every, int) and cfg.target_update_every >= 1,
        "target_update_every",
        cfg.target_update_every,
        "an integer >= 1",
    )
    require(
        isinstance(cfg.n_step, int) and 1 <= cfg.n_step <= cfg.buffer_size,
        "n_step",
        cfg.n_step,
        f"an integer in [1, buffer_size={cfg.buffer_size}]",
    )


def _check_schedule(cfg: DQNConfig) -> None:
    """Learning rate, discount and the ε schedule (finite in float32)."""
    # Every float the trainer computes with is float32: a value finite in float64 only
    # would train into NaN.
    require(
        math.isfinite(cfg.learning_rate) and 0 < cfg.learning_rate <= FLOAT32_MAX,
        "learning_rate",
        cfg.learning_rate,
        f"a float in (0, {FLOAT32_MAX:.3g}]",
    )
    require(0 <= cfg.discount <= 1, "discount", cfg.discount, "[0, 1]")
    require(0 <= cfg.eps_end <= 1, "eps_end", cfg.eps_end, "[0, 1]")
    require(
        cfg.eps_end <= cfg.eps_start <= 1,
        "eps_start",
        cfg.eps_start,
        f"[eps_end={cfg.eps_end}, 1]",
    )
    # ε is computed in float32: a decay that overflows it makes ε NaN at step 0.
    require(
        math.isfinite(cfg.eps_decay) and 0 <= cfg.eps_decay <= FLOAT32_MAX,
        "eps_decay",
        cfg.eps_decay,
        f"a finite float in [0, {FLOAT32_MAX:.3g}]",
    )


def _check_team_spirit(cfg: DQNConfig) -> None:
    """``team_spirit`` in [0, 1], and 0 unless the drones learn independently."""
    require(
        isinstance(cfg.team_spirit, (int, float)) and 0 <= cfg.team_spirit <= 1,
        "team_spirit",
        cfg.team_spirit,
        "a float in [0, 1]",
    )
    require(
        not cfg.team_spirit or cfg.learner == "iql",
        "team_spirit",
        cfg.team_spirit,
        f"0 with learner={cfg.learner!r} (it mixes independent learners' rewards; "
        "VDN trains on the team reward)",
    )


def _check_options(cfg: DQNConfig) -> None:
    """The choices, the learner options, the drop's seed and the antennas."""
    require_choice("eps_schedule", cfg.eps_schedule, EPS_SCHEDULES)
    require_choice("target_update_unit", cfg.target_update_unit, TARGET_UPDATE_UNITS)
    require_choice("optimizer", cfg.optimizer, OPTIMIZERS)
    require_choice("learner", cfg.learner, LEARNERS)
    require(
        cfg.optimizer != "sparse_adam" or cfg.env.obs_mode == "index",
        "optimizer",
        cfg.optimizer,
        "'adam' with obs_mode='features' (sparse_adam updates rows of the one-hot layer)",
    )
    for name in ("double_dqn", "exploring_starts", "dueling"):
        require(isinstance(getattr(cfg, name), bool), name, getattr(cfg, name), "True or False")
    require_choice("loss", cfg.loss, LOSSES)
    require_choice("shaping_potential", cfg.shaping_potential, SHAPING_POTENTIALS)
    if cfg.shaping_potential == "matching":
        count = num_assignments(cfg.env.num_uavs, cfg.env.num_users)
        require(
            count <= MAX_ASSIGNMENTS,
            "shaping_potential",
            cfg.shaping_potential,
            f"'coverage' here: {cfg.env.num_uavs} drones and {cfg.env.num_users} users have "
            f"{count:.3g} one-to-one assignments, over the {MAX_ASSIGNMENTS} 'matching' "
            "enumerates",
        )
    require(
        not cfg.dueling or cfg.env.obs_mode != "index",
        "dueling",
        cfg.dueling,
        "False with obs_mode='index' (the one-hot layer's lazy Adam reads the paper's head; "
        "use obs_mode='features' or 'relative')",
    )
    require(
        math.isfinite(cfg.huber_delta) and 0 < cfg.huber_delta <= FLOAT32_MAX,
        "huber_delta",
        cfg.huber_delta,
        f"a float in (0, {FLOAT32_MAX:.3g}]",
    )
    require(0 < cfg.target_tau <= 1, "target_tau", cfg.target_tau, "(0, 1]")
    require(
        isinstance(cfg.shaping_weight, (int, float))
        and math.isfinite(cfg.shaping_weight)
        and 0 <= cfg.shaping_weight <= FLOAT32_MAX,
        "shaping_weight",
        cfg.shaping_weight,
        f"a float in [0, {FLOAT32_MAX:.3g}]",
    )
    _check_team_spirit(cfg)
    if cfg.exploring_starts:
        require(
            cfg.env.num_uavs <= cfg.env.num_cells,
            "exploring_starts",
            cfg.exploring_starts,
            f"False with more drones ({cfg.env.num_uavs}) than lattice points "
            f"({cfg.env.num_cells})",
        )
    require(
        isinstance(cfg.users_seed, int) and 0 <= cfg.users_seed < 2**32,
        "users_seed",
        cfg.users_seed,
        "an integer in [0, 2**32 - 1]",
    )
    jaxuav.validate_physics(cfg.env, **cfg.physical)


def num_assignments(num_uavs: int, num_users: int) -> int:
    """One-to-one assignments between the smaller and the larger set: ``n! / (n - k)!``."""
    small, large = sorted((num_uavs, num_users))
    return int(np.prod(np.arange(large - small + 1, large + 1, dtype=np.float64)))


def chunk_size(config: DQNConfig) -> int:
    """Episodes per compiled chunk; ``ValueError`` unless one chunk size serves the run."""
    chunk = min(config.chunk_episodes, config.num_episodes)
    if config.num_episodes % chunk:
        raise ValueError(
            f"chunk_episodes={config.chunk_episodes} is out of range: allowed a divisor of "
            f"num_episodes={config.num_episodes}, so that one compiled chunk serves the run"
        )
    return chunk


#: Base seeds are taken as 32 bits (x64 off): a larger one would repeat a smaller one.
MAX_SEED = 2**32 - 1


def check_seeds(num_seeds, base_seed=0) -> None:
    """``ValueError`` naming ``--seeds`` or ``--seed`` unless both are in range."""
    require(
        isinstance(num_seeds, int) and 1 <= num_seeds <= 2**16,
        "seeds",
        num_seeds,
        "an integer in [1, 65536]",
    )
    require(
        isinstance(base_seed, int) and 0 <= base_seed <= MAX_SEED,
        "seed",
        base_seed,
        f"an integer in [0, {MAX_SEED}]",
    )


def _quick() -> DQNConfig:
    # Same network, memory and batch as the paper; an episode of 200 steps, ε decayed
    # over the first half of 150 episodes, a faster learning rate and target sync.
    episodes, length = 150, 200
    return DQNConfig(
        env=jaxuav.EnvConfig(episode_length=length),
        num_episodes=episodes,
        learning_rate=1e-3,
        eps_decay=5.0 / (0.5 * episodes * length),
        target_update_every=5,
        chunk_episodes=25,
    )


def _tiny() -> DQNConfig:
    # 1 drone, 1 user, 1 pilot, 3x3 lattice: small enough to learn in seconds.
    episodes, length = 60, 100
    return DQNConfig(
        env=jaxuav.EnvConfig(
            num_uavs=1, num_users=1, num_pilots=1, lattice_spacing_m=250.0, episode_length=length
        ),
        num_episodes=episodes,
        hidden_size=64,
        learning_rate=3e-3,
        eps_decay=5.0 / (0.5 * episodes * length),
        target_update_every=2,
        chunk_episodes=20,
    )


def _tuned() -> DQNConfig:
    # Chosen by the study (docs/study.md). Feature observations: position generalises
    # across the lattice, so what a drone learns near a user carries to the cells on the
    # way there. Each drone learns from its own users' streams (the share of the team
    # reward it controls; their sum is the team reward) and sets only its own users'
    # power. Double DQN with 3-step returns over a 10 000-transition memory, Adam 3e-4,
    # the quick schedule stretched to 800 episodes.
    episodes, length = 800, 200
    return DQNConfig(
        env=jaxuav.EnvConfig(
            episode_length=length,
            obs_mode="features",
            reward_mode="per_agent",
            power_action_scope="own_users",
        ),
        num_episodes=episodes,
        buffer_size=10_000,
        learning_rate=3e-4,
        eps_decay=5.0 / (0.5 * episodes * length),
        target_update_every=5,
        double_dqn=True,
        n_step=3,
        chunk_episodes=100,
    )


def _any_drop() -> DQNConfig:
    # Beyond the paper: one policy for every user drop (docs/study.md). ``tuned`` with a
    # new drop at every reset and observations that see the users and the other drones
    # (offsets), so that what is learned is where to fly given the users, not where
    # this drop's users stand. A minibatch of 64: a policy over drops is a function of the
    # users' offsets, which 10 transitions a step fit too noisily. Shaping towards the
    # users (w = 100), and independent learners whose reward is 90 % an equal share of the
    # team's (team_spirit 0.9): on the tuning seeds and drops (docs/study.md, t3 -> t7 ->
    # t18) the mean goes 80.7 -> 79.5 -> 95.7 %; value decomposition (t11, 90.1 %) and
    # the whole team share (t19, 88.0 %) leave the second drone parked on its corner.
    tuned = _tuned()
    return dataclasses.replace(
        tuned,
        env=dataclasses.replace(tuned.env, users="per_episode", obs_mode="relative"),
        batch_size=64,
        shaping_weight=100.0,
        team_spirit=0.9,
    )


PRESETS = {
    "paper": DQNConfig,  # Figure 1: 2 drones, 2 users, 2 pilots, M = 100, n = 3, Table II
    "quick": _quick,
    "tiny": _tiny,
    "tuned": _tuned,  # beyond the paper: the study's chosen learner (docs/study.md)
    "any-drop": _any_drop,  # beyond the paper: one policy for every user drop
}


def preset(name: str, **overrides) -> DQNConfig:
    """A named configuration with field overrides.

    ``env`` fields go in ``env_overrides``; ``physics`` replaces the preset's physical
    constants field by field.
    """
    if name not in PRESETS:
        raise ValueError(f"preset={name!r} is not known: allowed {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    env_overrides = overrides.pop("env_overrides", {}) or {}
    if env_overrides:
        overrides["env"] = dataclasses.replace(cfg.env, **env_overrides)
    if "physics" in overrides:  # the preset's physics, with these fields replaced
        overrides["physics"] = {**cfg.physical, **dict(_physics_pairs(overrides["physics"]))}
    return dataclasses.replace(cfg, **overrides)
