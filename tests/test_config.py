"""Bad configuration and parameter values fail when built, naming the field and the range."""

import jax
import numpy as np
import pytest

import jaxuav

USERS = [[100.0, 100.0], [400.0, 350.0]]


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"num_uavs": 0}, "num_uavs"),
        ({"num_users": -1}, "num_users"),
        ({"num_pilots": 1.5}, "num_pilots"),
        ({"num_power_levels": 1}, "num_power_levels"),
        ({"lattice_spacing_m": 30.0}, "lattice_spacing_m"),
        ({"lattice_spacing_m": 0.0}, "lattice_spacing_m"),
        ({"area_m": float("nan")}, "area_m"),
        ({"area_m": 1e300, "lattice_spacing_m": 1e300}, "area_m"),  # NaN rewards in float32
        ({"episode_length": 0}, "episode_length"),
        ({"mu_mode": "exact"}, "mu_mode"),
        ({"beta_convention": "db"}, "beta_convention"),
        ({"obs_mode": "pixels"}, "obs_mode"),
        ({"reward_mode": "mean"}, "reward_mode"),
        ({"pilot_power": "min"}, "pilot_power"),
        ({"power_action_scope": "none"}, "power_action_scope"),
        ({"start": "centre"}, "start"),
    ],
)
def test_bad_config_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field) as err:
        jaxuav.EnvConfig(**kwargs)
    assert "allowed" in str(err.value)


@pytest.mark.parametrize(
    "physical, users, field",
    [
        ({"pilot_length": 1.0}, USERS, "pilot_length"),
        ({"pilot_length": 10.5}, USERS, "pilot_length"),
        ({"num_antennas": 2.0}, USERS, "num_antennas"),
        ({"p_min_w": 0.6}, USERS, "p_max_w"),
        ({"p_min_w": 0.0}, USERS, "p_min_w"),
        ({"noise_w": 0.0}, USERS, "noise_w"),
        ({"noise_w": float("nan")}, USERS, "noise_w"),
        ({"height_m": -1.0}, USERS, "height_m"),
        ({"path_loss_exponent": 0.0}, USERS, "path_loss_exponent"),
        ({}, [[100.0, 100.0], [600.0, 350.0]], "user_xy_m"),
        ({}, [[100.0, 100.0]], "user_xy_m.shape"),
    ],
)
def test_bad_params_name_field(physical, users, field):
    with pytest.raises(ValueError, match=field) as err:
        jaxuav.make_params(jaxuav.EnvConfig(), users, **physical)
    assert "allowed" in str(err.value)


def test_bad_start_points():
    cfg = jaxuav.EnvConfig()
    with pytest.raises(ValueError, match="uav_start_xy_m"):
        jaxuav.make_params(cfg, USERS, [[10.0, 0.0], [500.0, 500.0]])
    with pytest.raises(ValueError, match="uav_start_xy_m.shape"):
        jaxuav.make_params(cfg, USERS, [[0.0, 0.0]])


def test_unknown_field_is_rejected():
    with pytest.raises(ValueError, match="antennas"):
        jaxuav.make_params(jaxuav.EnvConfig(), USERS, antennas=10)


def test_stacked_params_are_validated_elementwise():
    cfg = jaxuav.EnvConfig()
    good = jaxuav.make_params(cfg, USERS)
    stacked = jaxuav.stack_params([good, good.replace(num_antennas=good.num_antennas * 0 + 1)])
    with pytest.raises(ValueError, match="num_antennas"):
        jaxuav.validate_params(stacked, cfg)


def test_default_params_draw_distinct_lattice_users():
    cfg = jaxuav.EnvConfig(num_users=4)
    a = np.asarray(jaxuav.default_params(cfg, jax.random.key(0)).user_xy_m)
    b = np.asarray(jaxuav.default_params(cfg, jax.random.key(1)).user_xy_m)
    assert len({tuple(u) for u in a}) == 4
    assert np.all(a % 50.0 == 0) and np.all((a >= 0) & (a <= 500))
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, jaxuav.default_params(cfg, jax.random.key(0)).user_xy_m)


def test_derived_sizes_match_paper():
    cfg = jaxuav.EnvConfig()
    assert cfg.lattice_side == 11 and cfg.num_cells == 121
    assert cfg.num_actions == 12 and cfg.num_states == 1936
    levels = jaxuav.power_levels_w(jaxuav.make_params(cfg, USERS), cfg)
    np.testing.assert_allclose(levels, [0.0, 0.005, 0.2525, 0.5], rtol=1e-6)


def test_make_registry():
    env = jaxuav.make("UAVMIMO-v0", num_users=3)
    assert env.num_actions == 4 + 2 * 3 * 2
    with pytest.raises(ValueError, match="not registered"):
        jaxuav.make("CartPole-v1")
