"""Adapters to the Python RL ecosystem, each an optional extra.

* :class:`GymnasiumEnv` (``pip install "jaxuav[gymnasium]"``): a ``gymnasium.Env``;
  importing it registers ``"jaxuav/UAVMIMO-v0"``.
* :class:`UAVParallelEnv` (``pip install "jaxuav[pettingzoo]"``): a PettingZoo
  ``ParallelEnv``, one agent per drone.
* :class:`JaxMARLEnv` (``pip install "jaxuav[jaxmarl]"``): a JaxMARL
  ``MultiAgentEnv``; pure JAX, so it jits and vmaps like the core.

The first two step the same jitted core (:class:`jaxuav.wrappers.host.HostEnv`) one
transition at a time; for throughput, vmap :func:`jaxuav.step` or :class:`JaxMARLEnv`.
"""

from __future__ import annotations

_ADAPTERS = {
    "GymnasiumEnv": ("jaxuav.wrappers.gymnasium_env", "gymnasium"),
    "UAVParallelEnv": ("jaxuav.wrappers.pettingzoo_env", "pettingzoo"),
    "JaxMARLEnv": ("jaxuav.wrappers.jaxmarl_env", "jaxmarl"),
}

__all__ = sorted(_ADAPTERS)


def __getattr__(name: str):
    # Import on first use, so that `import jaxuav.wrappers` works without the extras.
    if name not in _ADAPTERS:
        raise AttributeError(f"module 'jaxuav.wrappers' has no attribute {name!r}")
    module, extra = _ADAPTERS[name]
    try:
        import importlib

        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as err:
        raise ImportError(
            f"jaxuav.wrappers.{name} needs the [{extra}] extra: pip install 'jaxuav[{extra}]' "
            f"({err})"
        ) from err
