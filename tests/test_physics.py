"""Physics against docs/model.md §7.1-§7.2 reference numbers and the §1.8 properties."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import jaxuav
from jaxuav import physics
from tests.conftest import x64

R2_USERS = [[100.0, 100.0], [400.0, 350.0]]
# Hypothesis draws many shapes; one compiled program per shape beats op-by-op dispatch.
sinr = jax.jit(jaxuav.sinr, static_argnames=("mu_mode", "beta_convention", "pilot_power_mode"))
sinr_kernel = jax.jit(jaxuav.sinr_from_gains, static_argnames=("mu_mode", "implementation"))


def one_link_se(precision_tol, power_w=0.5, **kw):
    beta_convention = kw.pop("beta_convention", "power")
    cfg = jaxuav.EnvConfig(num_uavs=1, num_users=1, num_pilots=1)
    params = jaxuav.make_params(cfg, [[250.0, 250.0]], [[250.0, 250.0]], **kw)
    gamma = jaxuav.sinr(
        params.uav_start_xy_m,
        params.user_xy_m,
        jnp.full((1, 1), power_w, params.noise_w.dtype),
        params,
        beta_convention=beta_convention,
    )
    return float(gamma[0, 0]), float(jaxuav.spectral_efficiency(gamma)[0, 0])


@pytest.mark.parametrize(
    "kwargs, gamma_ref, se_ref",
    [
        ({}, 4.499918e5, 18.779542),
        ({"power_w": 0.005}, 4.491833e3, 12.133410),
        ({"num_antennas": 10}, 4.090835e4, 15.320143),
        ({"beta_convention": "literal"}, 4.499999e7, 25.423421),
        ({"power_w": 500.0, "p_max_w": 500.0}, 4.5e8, 28.745350),
    ],
    ids=["base", "5mW", "M10", "literal-beta", "mW-as-W"],
)
def test_r1_single_link(precision, kwargs, gamma_ref, se_ref):
    gamma, se = one_link_se(precision, **kwargs)
    assert gamma == pytest.approx(gamma_ref, rel=max(precision, 2e-6))
    assert se == pytest.approx(se_ref, rel=precision, abs=1e-6)


def r2(mu_mode, power_w, uav_xy=R2_USERS):
    cfg = jaxuav.EnvConfig(mu_mode=mu_mode)
    params = jaxuav.make_params(cfg, R2_USERS, uav_xy)
    dtype = params.noise_w.dtype
    return jaxuav.sinr(
        jnp.asarray(uav_xy, dtype),
        params.user_xy_m,
        jnp.asarray(power_w, dtype),
        params,
        mu_mode=mu_mode,
    )


DISTINCT = [[0.5, 0.0], [0.0, 0.5]]
SHARED = [[0.5, 0.0], [0.5, 0.0]]


@pytest.mark.parametrize(
    "mu_mode, power, gamma_ref, se_ref",
    [
        ("error_all", DISTINCT, 412503.6, 18.654051),
        ("strict", DISTINCT, 1602.99, 10.647447),
        ("error_all", SHARED, 198.7067, 7.641739),
        ("strict", SHARED, 198.7067, 7.641739),
    ],
)
def test_r2_two_cells(precision, mu_mode, power, gamma_ref, se_ref):
    gamma = r2(mu_mode, power)
    active = np.asarray(power) > 0
    se = np.asarray(jaxuav.spectral_efficiency(gamma))
    np.testing.assert_allclose(np.asarray(gamma)[active], gamma_ref, rtol=max(precision, 1e-5))
    np.testing.assert_allclose(se[active], se_ref, rtol=precision)
    assert np.all(se[~active] == 0)


def test_r2_cross_gain_and_interference_free_benchmark(precision):
    cfg = jaxuav.EnvConfig()
    params = jaxuav.make_params(cfg, R2_USERS, R2_USERS)
    beta = jaxuav.large_scale_gain(params.user_xy_m, params.user_xy_m, 100.0, 2.0, 1.0)
    np.testing.assert_allclose(np.diag(beta), 1e-4, rtol=precision)
    np.testing.assert_allclose(beta[0, 1], 6.153846e-6, rtol=max(precision, 1e-6))
    # Interference-free: each user alone with its drone (seed eq. (6) semantics).
    alone = [
        float(jaxuav.spectral_efficiency(r2("error_all", [[0.5, 0.0], [0.0, 0.0]]))[0, 0]),
        float(jaxuav.spectral_efficiency(r2("error_all", [[0.0, 0.0], [0.5, 0.0]]))[1, 0]),
    ]
    assert sum(alone) == pytest.approx(37.559085, rel=precision)
    assert 2000 * sum(alone) == pytest.approx(75118.17, rel=precision)


def test_power_budget_scales_only_rows_over_budget():
    requested = jnp.array([[0.5, 0.5], [0.1, 0.2], [0.0, 0.0]])
    scaled = physics.apply_power_budget(requested, 0.5)
    np.testing.assert_allclose(scaled, [[0.25, 0.25], [0.1, 0.2], [0.0, 0.0]], rtol=1e-6)


# ---------------------------------------------------------------- properties (docs/model.md §1.8)

coord = st.floats(0.0, 500.0, allow_nan=False)


@st.composite
def networks(draw, max_uavs=3, max_users=4, max_pilots=3):
    num_uavs = draw(st.integers(1, max_uavs))
    num_users = draw(st.integers(1, max_users))
    num_pilots = draw(st.integers(1, max_pilots))
    uav = np.array(draw(st.lists(st.tuples(coord, coord), min_size=num_uavs, max_size=num_uavs)))
    users = np.array(
        draw(st.lists(st.tuples(coord, coord), min_size=num_users, max_size=num_users))
    )
    level = st.sampled_from([0.0, 0.005, 0.1, 0.2525, 0.5])
    power = np.array(
        draw(
            st.lists(
                st.lists(level, min_size=num_pilots, max_size=num_pilots),
                min_size=num_users,
                max_size=num_users,
            )
        )
    )
    antennas = draw(st.sampled_from([10, 20, 50, 100]))
    return uav, users, power, antennas


def params_for(uav, users, antennas, **kw):
    cfg = jaxuav.EnvConfig(
        num_uavs=len(uav), num_users=len(users), num_pilots=max(1, kw.pop("pilots", 1))
    )
    return jaxuav.make_params(cfg, users, jnp.zeros((len(uav), 2)), num_antennas=antennas, **kw)


@given(networks(), st.floats(1e-3, 1e3))
def test_scaling_powers_and_noise_leaves_sinr_unchanged(net, factor):
    uav, users, power, antennas = net
    with x64(True):
        base = params_for(uav, users, antennas, pilots=power.shape[1])
        scaled = base.replace(noise_w=base.noise_w * factor, p_max_w=base.p_max_w * factor)
        g0 = sinr(jnp.asarray(uav), base.user_xy_m, jnp.asarray(power), base)
        g1 = sinr(jnp.asarray(uav), base.user_xy_m, jnp.asarray(power) * factor, scaled)
        np.testing.assert_allclose(g1, g0, rtol=1e-9)


@given(networks())
def test_sinr_is_finite_nonnegative_and_zero_when_off(net):
    uav, users, power, antennas = net
    params = params_for(uav, users, antennas, pilots=power.shape[1])
    gamma = np.asarray(sinr(jnp.asarray(uav), params.user_xy_m, jnp.asarray(power), params))
    assert gamma.shape == power.shape
    assert np.all(np.isfinite(gamma)) and np.all(gamma >= 0)
    assert np.all(gamma[power == 0] == 0) and np.all(gamma[power > 0] > 0)


@given(coord, coord, coord, coord, st.floats(0.005, 0.5), st.sampled_from([10, 30, 100]))
def test_single_user_closed_form(ux, uy, qx, qy, p_w, antennas):
    with x64(True):
        params = params_for(np.array([[qx, qy]]), np.array([[ux, uy]]), antennas)
        gamma = float(
            sinr(jnp.array([[qx, qy]]), params.user_xy_m, jnp.array([[p_w]]), params)[0, 0]
        )
        d2 = (ux - qx) ** 2 + (uy - qy) ** 2 + 100.0**2
        pb = p_w / d2 / 1e-8
        tau = 10.0
        assert gamma == pytest.approx((antennas - 1) * tau * pb**2 / (1 + (tau + 1) * pb), rel=1e-9)


def test_single_user_high_snr_asymptote():
    with x64(True):
        params = params_for(np.zeros((1, 2)), np.zeros((1, 2)), 100, noise_w=1e-16)
        gamma = float(sinr(jnp.zeros((1, 2)), params.user_xy_m, jnp.array([[0.5]]), params)[0, 0])
        assert gamma == pytest.approx(99 * 10 * 0.5e-4 / 1e-16 / 11, rel=1e-6)


@pytest.mark.parametrize("mu_mode", ["error_all", "strict"])
def test_pilot_contamination_ceiling(mu_mode):
    """Shared pilot, one user per drone, equal powers: γ1 -> (β11/β21)² as M -> ∞."""
    with x64(True):
        gammas = []
        for antennas in [100, 1e4, 1e8]:
            params = params_for(np.array(R2_USERS), np.array(R2_USERS), antennas)
            gammas.append(
                float(
                    sinr(
                        params.user_xy_m,
                        params.user_xy_m,
                        jnp.array([[0.5], [0.5]]),
                        params,
                        mu_mode=mu_mode,
                    )[0, 0]
                )
            )
        assert gammas[0] < gammas[1] < gammas[2]
        assert gammas[2] == pytest.approx(16.25**2, rel=1e-5)


@given(networks(), st.data())
def test_adding_a_stream_never_raises_another_streams_sinr(net, data):
    uav, users, power, antennas = net
    g = data.draw(st.integers(0, power.shape[0] - 1))
    w = data.draw(st.integers(0, power.shape[1] - 1))
    with x64(True):
        params = params_for(uav, users, antennas, pilots=power.shape[1])
        without = power.copy()
        without[g, w] = 0.0
        more = without.copy()
        more[g, w] = 0.5
        # error_all only: under strict ZF a new stream can make a drone start estimating
        # a pilot, which suppresses other cells' users on it and may *raise* their SINR
        # (hypothesis found such a case, e.g. M = 10, 3 users, 2 drones).
        for mode in ("error_all",):
            g0 = np.asarray(
                sinr(jnp.asarray(uav), params.user_xy_m, jnp.asarray(without), params, mu_mode=mode)
            )
            g1 = np.asarray(
                sinr(jnp.asarray(uav), params.user_xy_m, jnp.asarray(more), params, mu_mode=mode)
            )
            others = np.ones_like(power, bool)
            others[g, w] = False
            assert np.all(g1[others] <= g0[others] * (1 + 1e-12))


@given(networks(), st.randoms(use_true_random=False))
def test_relabelling_users_permutes_sinr(net, rnd):
    uav, users, power, antennas = net
    perm = list(range(len(users)))
    rnd.shuffle(perm)
    with x64(True):
        params = params_for(uav, users, antennas, pilots=power.shape[1])
        permuted = params.replace(user_xy_m=params.user_xy_m[np.array(perm)])
        g0 = np.asarray(sinr(jnp.asarray(uav), params.user_xy_m, jnp.asarray(power), params))
        g1 = np.asarray(
            sinr(jnp.asarray(uav), permuted.user_xy_m, jnp.asarray(power[perm]), permuted)
        )
        np.testing.assert_allclose(g1, g0[perm], rtol=1e-9)


@given(networks())
def test_sinr_float32_matches_float64(net):
    uav, users, power, antennas = net
    params = params_for(uav, users, antennas, pilots=power.shape[1])
    g32 = np.asarray(sinr(jnp.asarray(uav), params.user_xy_m, jnp.asarray(power), params))
    with x64(True):
        p64 = params_for(uav, users, antennas, pilots=power.shape[1])
        g64 = np.asarray(
            sinr(jnp.asarray(uav, jnp.float64), p64.user_xy_m, jnp.asarray(power), p64)
        )
    np.testing.assert_allclose(g32, g64, rtol=2e-4, atol=1e-6)


def test_sinr_is_differentiable_in_positions():
    params = params_for(np.array(R2_USERS), np.array(R2_USERS), 100, pilots=2)

    def total_se(uav_xy):
        return jnp.sum(
            jaxuav.spectral_efficiency(sinr(uav_xy, params.user_xy_m, jnp.array(DISTINCT), params))
        )

    grad = jax.grad(total_se)(jnp.array([[120.0, 100.0], [400.0, 350.0]]))
    assert np.all(np.isfinite(grad))
    assert grad[0, 0] < 0  # moving drone 0 back towards its user (x = 100) raises the rate


@given(networks(), st.sampled_from(["error_all", "strict"]))
def test_unrolled_kernel_equals_vectorized_kernel(net, mu_mode):
    uav, users, power, antennas = net
    with x64(True):
        params = params_for(uav, users, antennas, pilots=power.shape[1])
        beta = jaxuav.large_scale_gain(jnp.asarray(uav), params.user_xy_m, 100.0, 2.0, 1.0)
        args = (beta, jaxuav.associate(beta), jnp.asarray(power), jnp.asarray(power), 1e-8)
        kernels = {
            impl: np.asarray(
                sinr_kernel(*args, antennas, 10.0, mu_mode=mu_mode, implementation=impl)
            )
            for impl in ("unrolled", "vectorized")
        }
        np.testing.assert_allclose(kernels["unrolled"], kernels["vectorized"], rtol=1e-12)
