"""``python -m figures.episode``: one greedy episode of a CLI run as a GIF and its last frame."""

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from figures import episode  # noqa: E402
from tests.options import DENSE_ADAM
from train import dqn, evaluate  # noqa: E402

RUN = ["--preset", "tiny", "--uavs", "2", "--users", "2", "--pilots", "2", "--seeds", "2"]
RUN += ["--episodes", "2", "--chunk-episodes", "2", "--episode-length", "30"]
RUN += ["--no-plot", "--no-progress", *DENSE_ADAM]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    dqn.main([*RUN, "--out", str(out), "--name", "r"])
    return out / "r"


def test_the_animation_plays_the_episode_evaluate_plays(run):
    from PIL import Image

    gif, png = episode.main([str(run), "--seed", "1", "--frames", "7"])
    assert gif == run / "episode-seed1.gif" and png == run / "episode-seed1.png"
    with Image.open(gif) as image:
        assert image.n_frames == 7
    assert png.stat().st_size > 0
    trace, _, _ = evaluate.greedy_episode(run, seed=1)
    assert trace["uav_xy_m"].shape == (30, 2, 2) and trace["power_w"].shape == (30, 2, 2)
    played = evaluate.evaluate(run)["mean_reward_per_step_per_seed"][1]
    np.testing.assert_allclose(trace["team_reward"].mean(), played, rtol=1e-5)


def test_stream_labels_name_each_users_pilot_and_level():
    power = np.array([[0.0, 0.5], [0.0, 0.0], [1 / 6, 0.0]])
    assert episode.stream_labels(power, 0.5, 3) == ["p1 L3", "off", "p0 L1"]
    assert list(episode.frame_steps(30, 7)) == [0, 5, 10, 14, 19, 24, 29]
    assert list(episode.frame_steps(3, 80)) == [0, 1, 2]


@pytest.mark.parametrize(
    "extra, culprit", [(["--seed", "2"], "--seed 2"), (["--frames", "0"], "--frames 0")]
)
def test_bad_input_names_the_flag(run, extra, culprit, capsys):
    with pytest.raises(SystemExit) as exit_info:
        episode.main([str(run), *extra])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and len(err.splitlines()) == 1 and culprit in err, err


def test_an_existing_out_is_never_overwritten(run, tmp_path, capsys):
    mine = tmp_path / "mine.gif"
    mine.write_bytes(b"my own animation")
    with pytest.raises(SystemExit):
        episode.main([str(run), "--out", str(mine)])
    assert mine.read_bytes() == b"my own animation" and "exists" in capsys.readouterr().err
