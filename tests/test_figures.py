"""Figure 1 from one run and from several runs drawn as seeds."""

import json

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from figures import figure1  # noqa: E402
from train.config import preset  # noqa: E402
from train.run import io  # noqa: E402


def _fake_run(path, seeds, episodes, offset):
    path.mkdir()
    rng = np.random.default_rng(offset)
    team = offset + rng.random((seeds, episodes)).astype(np.float32)
    io.atomic_write_npz(
        path / "metrics.npz",
        {
            "episode_reward": np.stack([team, team], axis=-1),
            "team_reward": team,
            "stream_reward": np.repeat(team[..., None, None] / 4, 2, -1).repeat(2, -2),
        },
    )
    config = preset("tiny", env_overrides={"episode_length": 10})
    manifest = {"config": config.to_dict(), "num_seeds": seeds, "base_seed": 0}
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_several_runs_pool_their_seeds_over_their_common_episodes(tmp_path):
    _fake_run(tmp_path / "a", 1, 30, 0)
    _fake_run(tmp_path / "b", 2, 20, 5)
    pooled = figure1.load_runs([tmp_path / "a", tmp_path / "b"])
    assert pooled["team_reward"].shape == (3, 20)
    a = io.load_npz(tmp_path / "a" / "metrics.npz")["team_reward"]
    np.testing.assert_array_equal(pooled["team_reward"][0], a[0, :20])
    out = figure1.plot_run([tmp_path / "a", tmp_path / "b"], tmp_path / "f.png", window=5)
    assert out.stat().st_size > 10_000
    figure1.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "g.png")])
    assert (tmp_path / "g.png").exists()


def test_headline_reads_the_average_and_the_first_episodes(tmp_path):
    from figures import headline

    _fake_run(tmp_path / "a", 1, 30, 0)
    team = io.load_npz(tmp_path / "a" / "metrics.npz")["team_reward"]
    relaxed = float(team[0, 10:15].mean()) / 10  # per step; episode_length is 10
    bench = {"relaxed_interference_free_per_step": relaxed, "exact_lattice_per_step": None}
    (tmp_path / "a" / "benchmarks.json").write_text(json.dumps(bench))
    out = headline.headline(tmp_path / "a", window=5)
    np.testing.assert_allclose(out["final_average_per_step"][0], team[0, -5:].mean() / 10)
    averages = np.convolve(team[0], np.ones(5) / 5, mode="valid") / 10 / relaxed
    first = int(np.argmax(averages >= 0.9)) + 5
    assert out["first_episode_at_90_percent_of_relaxed"] == [first]
    assert out["final_fraction_of_relaxed"][0] == pytest.approx(averages[-1])


def test_a_figure_that_cannot_be_drawn_is_skipped_with_its_reason(tmp_path):
    from train.run.plots import draw_figure

    out = draw_figure(tmp_path / "missing-run")
    assert out.startswith("skipped: ") and "missing-run" in out, out
