"""Eq. (4) lower-bounds a genie Monte-Carlo with MMSE estimates and true ZF (docs/model.md §7.5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuav
from jaxuav import montecarlo

R2_USERS = [[100.0, 100.0], [400.0, 350.0]]
DISTINCT = [[0.5, 0.0], [0.0, 0.5]]
SHARED = [[0.5, 0.0], [0.5, 0.0]]


@pytest.mark.parametrize(
    "power, zf, mu_mode, genie_ref",
    [
        (DISTINCT, "own", "strict", 11.44),  # docs/model.md §7.5: genie 11.44 vs formula 10.65
        (SHARED, "own", "strict", 8.07),  # genie 8.07 vs formula 7.64
        (DISTINCT, "all", "error_all", None),
        (SHARED, "all", "error_all", None),
    ],
)
def test_closed_form_is_a_lower_bound_within_a_margin(power, zf, mu_mode, genie_ref):
    cfg = jaxuav.EnvConfig()
    params = jaxuav.make_params(cfg, R2_USERS)
    power = jnp.asarray(power)
    genie = np.asarray(
        montecarlo.genie_spectral_efficiency(
            jax.random.key(0), params.user_xy_m, params.user_xy_m, power, params, 600, zf
        )
    )
    closed = np.asarray(
        montecarlo.closed_form_spectral_efficiency(
            params.user_xy_m, params.user_xy_m, power, params, mu_mode
        )
    )
    on = np.asarray(power) > 0
    assert np.all(genie[~on] == 0)
    gap = genie[on] - closed[on]
    # A lower bound (gap > 0), and a tight one: within 1 bit/s/Hz per stream.
    assert np.all(gap > 0) and np.all(gap < 1.0), gap
    if genie_ref is not None:  # 600 draws: the per-stream mean is good to a few hundredths
        np.testing.assert_allclose(genie[on].mean(), genie_ref, atol=0.12)


def test_bad_zf_mode():
    cfg = jaxuav.EnvConfig()
    params = jaxuav.make_params(cfg, R2_USERS)
    with pytest.raises(ValueError, match="zf"):
        montecarlo.genie_spectral_efficiency(
            jax.random.key(0),
            params.user_xy_m,
            params.user_xy_m,
            jnp.zeros((2, 2)),
            params,
            2,
            "mmse",
        )
