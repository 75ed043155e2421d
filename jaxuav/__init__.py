"""jaxuav: massive-MIMO drone base stations as pure, jit- and vmap-able JAX functions.

Public API (everything else is an implementation detail)::

    cfg = jaxuav.EnvConfig(num_uavs=2, num_users=2, num_pilots=2, num_power_levels=3)
    params = jaxuav.default_params(cfg, key=jax.random.key(0))
    obs, state = jaxuav.reset(key, params, cfg)
    obs, state, reward, terminated, truncated, info = jaxuav.step(key, state, action, params, cfg)
    gamma = jaxuav.sinr(uav_xy_m, user_xy_m, power_w, params)

The model and every reading of the paper's ambiguities are in docs/model.md (see README).
"""

from jaxuav.config import (
    EnvConfig,
    EnvParams,
    default_params,
    make_params,
    power_levels_w,
    stack_params,
    validate_params,
    validate_physics,
)
from jaxuav.env import (
    EnvState,
    UAVEnv,
    action_space,
    make,
    network_reward,
    observation_size,
    observation_space,
    reset,
    step,
)
from jaxuav.physics import (
    apply_power_budget,
    associate,
    large_scale_gain,
    sinr,
    sinr_from_gains,
    spectral_efficiency,
    stream_reward,
)

__version__ = "0.1.0"

__all__ = [
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "UAVEnv",
    "action_space",
    "apply_power_budget",
    "associate",
    "default_params",
    "large_scale_gain",
    "make",
    "make_params",
    "network_reward",
    "observation_size",
    "observation_space",
    "power_levels_w",
    "reset",
    "sinr",
    "sinr_from_gains",
    "spectral_efficiency",
    "stack_params",
    "step",
    "stream_reward",
    "validate_params",
    "validate_physics",
]


def _register_gymnasium() -> None:
    """Make ``gymnasium.make("jaxuav/UAVMIMO-v0")`` work after ``import jaxuav`` alone.

    Only the entry point's name is registered, so the adapter (and the host core it jits)
    is imported when an environment is made, not here. ``max_episode_steps`` is the default
    ``episode_length``; the environment truncates its own episodes at its config's.
    """
    import importlib.util

    if importlib.util.find_spec("gymnasium") is None:
        return
    import gymnasium

    if "jaxuav/UAVMIMO-v0" not in gymnasium.registry:
        gymnasium.register(
            "jaxuav/UAVMIMO-v0",
            entry_point="jaxuav.wrappers.gymnasium_env:GymnasiumEnv",
            max_episode_steps=EnvConfig().episode_length,
        )


_register_gymnasium()
