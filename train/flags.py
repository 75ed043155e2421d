"""Command-line flags generated from the config dataclasses: every field has one.

Each field of :class:`jaxuav.EnvConfig` and :class:`train.config.DQNConfig` becomes
``--field-name`` (dest: the field's name), with the field's type, its choices where the
config validates against a tuple, and the first sentence of its docstring entry as help.
Each scalar field of :class:`jaxuav.EnvParams` (the physical constants) becomes one too
(``--noise-w``, ``--num-antennas``; dest ``physics_<field>``): they set
``DQNConfig.physics``.
Booleans get ``--field`` / ``--no-field``. A few fields keep the short flags the paper's
readers know as aliases (``--uavs``, ``--antennas``, ``--episodes``, …). Flags left out
stay ``None``: the preset's value holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import re

import jaxuav
from jaxuav import config as env_config
from train import config as dqn_config

ALIASES = {
    "num_uavs": "--uavs",
    "num_users": "--users",
    "num_pilots": "--pilots",
    "num_power_levels": "--levels",
    "lattice_spacing_m": "--lattice-spacing",
    "num_antennas": "--antennas",
    "num_episodes": "--episodes",
}
CHOICES = {
    "mu_mode": env_config.MU_MODES,
    "beta_convention": env_config.BETA_CONVENTIONS,
    "pilot_power": env_config.PILOT_POWER_MODES,
    "reward_mode": env_config.REWARD_MODES,
    "obs_mode": env_config.OBS_MODES,
    "power_action_scope": env_config.POWER_ACTION_SCOPES,
    "start": env_config.START_MODES,
    "users": env_config.USER_MODES,
    "drop": env_config.DROP_MODES,
    "eps_schedule": dqn_config.EPS_SCHEDULES,
    "target_update_unit": dqn_config.TARGET_UPDATE_UNITS,
    "optimizer": dqn_config.OPTIMIZERS,
    "loss": dqn_config.LOSSES,
    "learner": dqn_config.LEARNERS,
    "shaping_potential": dqn_config.SHAPING_POTENTIALS,
}
TYPES = {"int": int, "float": float, "str": str}


def field_docs(cls) -> dict[str, str]:
    """``{field: first sentence}`` from the ``Attributes:`` sections of ``cls``'s docstring."""
    docs: dict[str, str] = {}
    entry = re.compile(r"^ {6}([a-z_][a-z0-9_, ]*): (.*)$")
    names: list[str] = []
    for line in (cls.__doc__ or "").splitlines():
        match = entry.match(line)
        if match:
            names = [n.strip() for n in match.group(1).split(",")]
            for name in names:
                docs[name] = match.group(2).strip()
        elif line.startswith(" " * 8) and names:
            for name in names:
                docs[name] += " " + line.strip()
        else:
            names = []
    first = {k: re.split(r"\.\s+(?=[A-Z])", v)[0].rstrip(".") for k, v in docs.items()}
    return {k: v.replace("%", "%%") for k, v in first.items()}


def config_fields(cls) -> list[dataclasses.Field]:
    """The fields of ``cls`` that a flag sets (``env`` and ``physics`` are set field by field)."""
    if cls is jaxuav.EnvParams:
        return [f for f in dataclasses.fields(cls) if f.name in env_config.SCALAR_FIELDS]
    return [f for f in dataclasses.fields(cls) if f.name not in ("env", "physics")]


#: dest of a physical constant's flag: EnvConfig and DQNConfig keep their names free.
PHYSICS_DEST = "physics_{}"


#: Fields whose ``--field-name`` another flag already holds (``--users`` is ``num_users``).
RENAMED = {"users": "--user-drops"}


def flag_name(field: str) -> str:
    """The generated flag of a config field: ``--field-name``, or its :data:`RENAMED` one."""
    return RENAMED.get(field, "--" + field.replace("_", "-"))


def _add(group, field: dataclasses.Field, docs: dict[str, str], dest: str = "{}") -> None:
    names = [flag_name(field.name)]
    if field.name in ALIASES:
        names.append(ALIASES[field.name])
    kwargs = {"dest": dest.format(field.name), "default": None, "help": docs.get(field.name)}
    if field.type == "bool":
        group.add_argument(*names, action=argparse.BooleanOptionalAction, **kwargs)
        return
    if dest == PHYSICS_DEST:  # EnvParams fields are typed as arrays or floats
        kwargs.update(type=float, metavar=field.name.upper())
    else:
        kwargs["type"] = TYPES[field.type]
    if field.name in CHOICES:
        kwargs["choices"] = list(CHOICES[field.name])
    group.add_argument(*names, **kwargs)


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per config field, in three groups: the environment, physics, the learner."""
    groups = (
        (jaxuav.EnvConfig, "environment", "{}"),
        (jaxuav.EnvParams, "physics", PHYSICS_DEST),
        (dqn_config.DQNConfig, "learner", "{}"),
    )
    for cls, title, dest in groups:
        group = parser.add_argument_group(f"{title} ({cls.__name__} fields; default: the preset)")
        docs = field_docs(cls)
        for field in config_fields(cls):
            _add(group, field, docs, dest)


def overrides(args) -> tuple[dict, dict]:
    """``(env fields, run fields)`` that the flags set; the physics flags as ``physics``."""

    def given(cls):
        return {
            f.name: getattr(args, f.name)
            for f in config_fields(cls)
            if getattr(args, f.name) is not None
        }

    run = given(dqn_config.DQNConfig)
    physics = physics_overrides(args)
    if physics:
        run["physics"] = physics
    return given(jaxuav.EnvConfig), run


def physics_overrides(args) -> dict[str, float]:
    """The :class:`jaxuav.EnvParams` fields that the physics flags set."""
    fields = config_fields(jaxuav.EnvParams)
    values = {f.name: getattr(args, PHYSICS_DEST.format(f.name), None) for f in fields}
    return {name: value for name, value in values.items() if value is not None}
