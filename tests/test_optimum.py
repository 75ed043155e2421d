"""Relaxed centralized optimum (docs/model.md §4, §7.2, §7.4) and exact lattice optimum (§7.3)."""

import jax
import numpy as np
import pytest

import jaxuav
from jaxuav import optimum
from tests.conftest import x64

R2_USERS = [[100.0, 100.0], [400.0, 350.0]]


def test_r2_relaxed_optimum_puts_a_drone_above_each_user(precision):
    cfg = jaxuav.EnvConfig()
    result = optimum.relaxed_optimum(jaxuav.make_params(cfg, R2_USERS), cfg)
    assert sorted(map(tuple, result["uav_xy_m"])) == sorted(map(tuple, R2_USERS))
    assert result["log2_distance_sum"] == pytest.approx(13.287712, rel=1e-7)
    assert result["interference_free_per_step"] == pytest.approx(37.559085, rel=precision)
    assert result["per_episode"] == pytest.approx(75118.17, rel=precision)
    assert result["full_eq4_per_step"] == pytest.approx(37.308101, rel=max(precision, 4e-6))


@pytest.mark.parametrize("exponent, convention", [(2.0, "power"), (3.5, "power"), (2.0, "literal")])
def test_the_relaxed_optimum_takes_every_power_law(exponent, convention):
    cfg = jaxuav.EnvConfig(beta_convention=convention)
    params = jaxuav.make_params(cfg, R2_USERS, path_loss_exponent=exponent)
    optimum.require_power_law(params, cfg)  # does not raise


def test_the_relaxed_optimum_refuses_a_gain_that_is_not_a_power_law(monkeypatch):
    from jaxuav import physics

    power_law = physics.gains

    def breakpoint_model(uav_xy_m, user_xy_m, params, beta_convention="power"):
        beta = power_law(uav_xy_m, user_xy_m, params, beta_convention)
        d2 = jax.numpy.sum((user_xy_m[:, None] - uav_xy_m[None]) ** 2, -1) + params.height_m**2
        return jax.numpy.where(d2 > 200.0**2, beta * 200.0**2 / d2, beta)  # d^-4 beyond 200 m

    monkeypatch.setattr(physics, "gains", breakpoint_model)
    cfg = jaxuav.EnvConfig()
    with pytest.raises(ValueError, match="not a power law"):
        optimum.relaxed_optimum(jaxuav.make_params(cfg, R2_USERS), cfg)


@pytest.mark.parametrize(
    "users, x_ref, value_ref",
    [
        ([[200.0, 250.0], [300.0, 250.0]], 250.0, 13.609640),  # s <= 2h: the midpoint
        ([[50.0, 250.0], [450.0, 250.0]], 76.795, 15.287712),  # s > 2h: off the midpoint
    ],
)
def test_one_drone_two_users_closed_form(users, x_ref, value_ref):
    cfg = jaxuav.EnvConfig(num_uavs=1)
    result = optimum.relaxed_optimum(jaxuav.make_params(cfg, users), cfg)
    x, y = result["uav_xy_m"][0]
    assert min(x, 500 - x) == pytest.approx(x_ref, abs=1e-3) and y == pytest.approx(250.0)
    assert result["log2_distance_sum"] == pytest.approx(value_ref, abs=1e-6)
    midpoint = optimum.log_distance_sum(np.array([250.0, 250.0]), np.array(users), 100.0)
    assert result["log2_distance_sum"] <= midpoint + 1e-12


def test_grid_search_agrees_with_the_closed_form():
    users = np.array([[50.0, 250.0], [450.0, 250.0]])
    closed_xy, closed = optimum.best_single_drone_position(users, 100.0, 500.0)
    # The same two users plus a copy of the first: weights 2:1, so only the grid path runs.
    grid_xy, grid = optimum.best_single_drone_position(users[[0, 0, 1]], 100.0, 500.0, 1.0)
    assert closed == pytest.approx(15.287712, abs=1e-6)
    rng = np.random.default_rng(0)
    for q in rng.uniform(0, 500, size=(200, 2)):  # no random point beats the search
        assert grid <= optimum.log_distance_sum(q, users[[0, 0, 1]], 100.0) + 1e-9
    assert optimum.log_distance_sum(closed_xy, users, 100.0) == pytest.approx(closed)
    assert np.all((grid_xy >= 0) & (grid_xy <= 500))


@pytest.mark.parametrize("mu_mode, value_ref", [("error_all", 37.308101), ("strict", 33.256054)])
def test_r3_exact_lattice_optimum(mu_mode, value_ref):
    cfg = jaxuav.EnvConfig(mu_mode=mu_mode)
    result = optimum.exact_lattice_optimum(jaxuav.make_params(cfg, R2_USERS), cfg)
    assert result["num_evaluated"] == 121**2 * 4**4
    assert result["team_reward"] == pytest.approx(value_ref, rel=4e-6)
    level = result["power_level"]
    assert sorted(level.max(axis=1)) == [3, 3] and sorted(level.argmax(axis=1)) == [0, 1]
    xy = sorted(map(tuple, result["uav_xy_m"]))
    if mu_mode == "error_all":  # drones above the users, users on different pilots
        assert xy == sorted(map(tuple, R2_USERS))
    else:  # both users in one cell under the drone above u1; the other drone parked at (0, 0)
        assert xy == [(0.0, 0.0), (100.0, 100.0)]


def test_exact_optima_of_a_batch_of_drops_are_each_drops_own():
    cfg = jaxuav.EnvConfig(lattice_spacing_m=125.0, num_power_levels=2)
    params = jaxuav.make_params(cfg, R2_USERS)
    drops = np.array([R2_USERS, [[0.0, 0.0], [500.0, 500.0]], [[250.0, 250.0], [250.0, 375.0]]])
    batch = optimum.exact_lattice_optima(params, cfg, drops, chunk_size=7)
    assert batch["team_reward"].shape == (3,) and batch["uav_xy_m"].shape == (3, 2, 2)
    for d, users in enumerate(drops):
        alone = optimum.exact_lattice_optimum(jaxuav.make_params(cfg, users), cfg, chunk_size=7)
        assert batch["team_reward"][d] == pytest.approx(alone["team_reward"], rel=1e-6)
        # Its positions and levels give that value in the environment.
        cell = jax.numpy.asarray(batch["uav_xy_m"][d] / cfg.lattice_spacing_m, jax.numpy.int32)
        level = jax.numpy.asarray(batch["power_level"][d])
        value = optimum.team_reward_at(cell, level, jaxuav.make_params(cfg, users), cfg)
        assert float(value) == pytest.approx(batch["team_reward"][d], rel=1e-6)


def test_exact_optimum_in_float64_and_bounded_by_the_relaxed_value():
    with x64(True):
        cfg = jaxuav.EnvConfig()
        params = jaxuav.make_params(cfg, R2_USERS)
        exact = optimum.exact_lattice_optimum(params, cfg)["team_reward"]
        relaxed = optimum.relaxed_optimum(params, cfg)["interference_free_per_step"]
        assert exact == pytest.approx(37.308101, rel=1e-6)
        assert exact <= relaxed


def test_exact_optimum_refuses_an_infeasible_enumeration():
    cfg = jaxuav.EnvConfig(num_users=4, num_pilots=6)
    with pytest.raises(ValueError, match="max_enumeration"):
        optimum.exact_lattice_optimum(jaxuav.default_params(cfg, jax.random.key(0)), cfg)


@pytest.fixture(scope="module")
def r2_problem():
    cfg = jaxuav.EnvConfig()
    params = jaxuav.make_params(cfg, R2_USERS)
    return cfg, params, optimum.relaxed_optimum(params, cfg)["interference_free_per_step"]


def test_best_response_reaches_the_exact_optimum_on_r2(r2_problem):
    cfg, params, bound = r2_problem
    result = optimum.best_response(params, cfg, jax.random.key(0), num_starts=2)
    assert result["team_reward"] == pytest.approx(37.308101, rel=4e-6)
    assert all(v <= bound for v in result["per_start"])
    assert sorted(map(tuple, result["uav_xy_m"])) == sorted(map(tuple, R2_USERS))


def test_gradient_ascent_is_feasible_and_near_optimal_on_r2(r2_problem):
    cfg, params, bound = r2_problem
    result = optimum.gradient_ascent(params, cfg, jax.random.key(0), num_starts=4)
    assert 0.97 * 37.308101 <= result["team_reward"] <= bound
    assert result["continuous_team_reward"] <= bound
    level = result["power_level"]
    assert level.shape == (2, 2) and level.min() >= 0 and level.max() <= cfg.num_power_levels


@pytest.mark.parametrize("mu_mode", ["error_all", "strict"])
@pytest.mark.parametrize("num_uavs, num_users, drop", [(1, 3, 0), (2, 3, 1), (3, 3, 2), (2, 4, 3)])
def test_subset_dp_equals_the_enumeration(mu_mode, num_uavs, num_users, drop):
    cfg = jaxuav.EnvConfig(num_uavs=num_uavs, num_users=num_users, num_pilots=2, mu_mode=mu_mode)
    params = jaxuav.default_params(cfg, key=jax.random.key(100 + drop))
    dp = optimum.relaxed_optimum(params, cfg)
    enum = optimum.relaxed_optimum(params, cfg, method="enumerate")
    assert dp["log2_distance_sum"] == pytest.approx(enum["log2_distance_sum"], abs=1e-6)
    assert dp["interference_free_per_step"] == pytest.approx(
        enum["interference_free_per_step"], rel=1e-5
    )
    assert dp["full_eq4_per_step"] == pytest.approx(enum["full_eq4_per_step"], rel=1e-4)


def test_fast_subset_solver_matches_the_fine_grid():
    rng = np.random.default_rng(0)
    users = rng.uniform(0, 500, (5, 2))
    values, positions = optimum.subset_single_drone_values(users, 100.0, 500.0)
    for mask in (0b00111, 0b11010, 0b11111, 0b10101):
        members = users[[g for g in range(5) if mask >> g & 1]]
        _, grid_value = optimum.best_single_drone_position(members, 100.0, 500.0)
        assert values[mask] <= grid_value + 1e-7
        assert values[mask] == pytest.approx(grid_value, abs=1e-6)
        recomputed = optimum.log_distance_sum(positions[mask], members, 100.0)
        assert recomputed == pytest.approx(values[mask], abs=1e-9)


def test_partition_dp_uses_at_most_the_drones():
    # Three users, one drone: a single group; values make a split cheaper if allowed.
    values = np.array([0.0, 1.0, 1.0, 5.0, 1.0, 5.0, 5.0, 9.0])
    value, groups = optimum.best_partition(values, 3, 1)
    assert value == 9.0 and groups == [0b111]
    value, groups = optimum.best_partition(values, 3, 3)
    assert value == 3.0 and groups == [0b001, 0b010, 0b100]
    value, groups = optimum.best_partition(values, 3, 2)
    assert value == 6.0 and len(groups) == 2
