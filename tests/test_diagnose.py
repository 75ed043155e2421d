"""``train.diagnose``: a converged Q matches its return, a scaled Q does not, the period profile."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train import diagnose, dqn
from train.algos.dqn import make_env
from train.config import preset
from train.evaluate import load_params


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny preset (1 drone, 1 user) with γ = 0.5: Q converges to its return in 60 episodes."""
    out = tmp_path_factory.mktemp("diagnose")
    dqn.main(
        ["--preset", "tiny", "--seeds", "2", "--discount", "0.5", "--devices", "1", "--no-plot"]
        + ["--no-progress", "--out", str(out), "--name", "t"]
    )
    return out / "t"


def test_a_converged_q_matches_its_return(tiny_run, capsys):
    result = diagnose.main([str(tiny_run)])
    assert json.loads(capsys.readouterr().out)["seeds"] == json.loads(json.dumps(result["seeds"]))
    assert result["return_horizon_steps"] == 10  # 0.5^10 <= 1e-3
    for seed in result["seeds"]:
        (agent,) = seed["agents"]
        for play in ("greedy", "epsilon"):
            assert agent[play]["q_over_return"] == pytest.approx(1.0, abs=0.02)
            assert agent[play]["q_return_correlation"] > 0.99
        assert seed["greedy_settled_fraction_of_best_known"] == pytest.approx(1.0)
        assert agent["settled"]["repeat_share_of_second_half"] == 1.0
        assert agent["settled"]["action_is_noop"]  # at the optimum, every step repeats


def test_a_doubled_head_doubles_q_and_keeps_the_policy(tiny_run):
    """Scaling the output layer by 2 scales Q by 2 and leaves every argmax: the ratio doubles."""
    config, _, params = load_params(tiny_run)
    env, env_params = make_env(config)
    seed0 = jax.tree.map(lambda x: x[0], params)
    doubled = jax.tree_util.tree_map_with_path(
        lambda path, x: 2 * x if "output" in jax.tree_util.keystr(path) else x, seed0
    )
    length = config.steps_per_episode
    steps = length + diagnose.return_horizon(config.discount, length)
    terms = [
        diagnose.value_terms(
            diagnose.play(config, env, env_params, p, jax.random.key(0), steps, 0.0),
            config.discount,
            length,
        )
        for p in (seed0, doubled)
    ]
    one, two = (diagnose.agent_summary(jax.tree.map(np.asarray, t), 0) for t in terms)
    np.testing.assert_array_equal(terms[0]["return"], terms[1]["return"])
    assert two["q_over_return"] == pytest.approx(2 * one["q_over_return"], rel=1e-5)
    assert two["action_gap_median"] == pytest.approx(2 * one["action_gap_median"], rel=1e-5)


def test_discounted_returns_by_hand():
    rewards = jnp.asarray([[1.0], [2.0], [4.0]])
    np.testing.assert_allclose(
        diagnose.discounted_returns(rewards, 0.5)[:, 0], [1 + 1 + 1, 2 + 2, 4]
    )


def test_the_target_period_profile_finds_a_sawtooth():
    """Rewards that fall over each 6-episode period: first above last in every period."""
    config = preset("quick", target_update_every=6)
    episodes = np.arange(120)
    falling = 100.0 - 10.0 * (episodes % 6)  # per step
    team = np.stack([falling, falling[::-1]]) * config.steps_per_episode
    profile = diagnose.target_period_profile(team, config, relaxed=100.0)
    assert profile["period_episodes"] == 6 and profile["from_episode"] == 12
    assert profile["window_episodes"] == 3
    np.testing.assert_allclose(profile["profile_fraction_of_relaxed_per_seed"][0][:2], [1.0, 0.9])
    first, reversed_ = profile["share_of_periods_first_above_last_per_seed"]
    assert first == 1.0 and reversed_ < 1.0
    assert profile["first_minus_last_fraction_of_relaxed_per_seed"][0] == pytest.approx(0.3)
    steps = preset("quick", target_update_unit="steps", target_update_every=60)
    assert diagnose.target_period_profile(team, steps, 100.0) is None  # under an episode


def test_bad_flags_exit_2(tiny_run, tmp_path):
    for argv in (
        [str(tiny_run), "--epsilon", "1.5"],
        [str(tmp_path / "missing")],
        [str(tiny_run), "--out", str(tmp_path / "no" / "such.json")],
    ):
        with pytest.raises(SystemExit) as exit_info:
            diagnose.main(argv)
        assert exit_info.value.code == 2


def test_the_figure_draws(tiny_run, tmp_path):
    pytest.importorskip("matplotlib")
    from figures import diagnosis as figure

    path = tmp_path / "d.json"
    diagnose.main([str(tiny_run), "--out", str(path)])
    out = figure.main([str(path)])
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"


def test_the_correlation_of_a_constant_play_is_none():
    """A policy that never moves has a constant Q: no correlation, and never a NaN in JSON."""
    steady = np.full(50, 3.3, np.float32)  # float32 rounding leaves a nonzero std
    assert diagnose._correlation(steady, np.arange(50.0)) is None
    assert diagnose._correlation(np.arange(5.0), -2 * np.arange(5.0)) == pytest.approx(-1.0)
