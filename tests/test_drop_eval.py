"""``train.evaluate RUN --drops N``: every seed on held-out drops, each against its optimum."""

import numpy as np
import pytest

import jaxuav
from jaxuav import optimum
from train import dqn, evaluate

RUN = ["--preset", "tiny", "--uavs", "2", "--users", "2", "--pilots", "2", "--levels", "2"]
RUN += ["--lattice-spacing", "125", "--obs-mode", "relative", "--user-drops", "per_episode"]
RUN += ["--seeds", "2", "--episodes", "2", "--chunk-episodes", "2", "--episode-length", "20"]
RUN += ["--no-plot", "--no-progress", "--no-reference"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    dqn.main([*RUN, "--out", str(out), "--name", "r"])
    return out / "r"


def test_every_seed_on_every_drop_against_that_drops_exact_optimum(run):
    result = evaluate.main([str(run), "--drops", "3", "--drops-seed", "1000"])
    final = np.asarray(result["greedy_final_per_step_per_drop"])
    reference = np.asarray(result["reference_per_step_per_drop"])
    assert final.shape == (2, 3) and result["reference"] == "exact_lattice"
    np.testing.assert_allclose(result["greedy_final_fraction_per_drop"], final / reference)
    cfg = jaxuav.EnvConfig(
        num_power_levels=2, lattice_spacing_m=125.0, episode_length=20, obs_mode="relative"
    )
    for users, value in zip(result["user_xy_m_per_drop"], reference, strict=True):
        exact = optimum.exact_lattice_optimum(jaxuav.make_params(cfg, users), cfg)
        assert value == pytest.approx(exact["team_reward"], rel=1e-5)
        assert len({tuple(u) for u in users}) == 2
    assert (final <= reference * (1 + 1e-5)).all()  # no policy beats a drop's optimum
    again = evaluate.main([str(run), "--drops", "3", "--drops-seed", "1000"])
    assert again == result  # the same key, the same drops and values
    other = evaluate.main([str(run), "--drops", "3", "--drops-seed", "1001"])
    assert other["user_xy_m_per_drop"] != result["user_xy_m_per_drop"]


@pytest.mark.parametrize(
    "extra, culprit",
    [(["--drops", "0"], "--drops 0"), (["--drops", "2", "--drops-seed", "-1"], "--drops-seed -1")],
)
def test_bad_drop_flags_name_the_flag(run, extra, culprit, capsys):
    with pytest.raises(SystemExit) as exit_info:
        evaluate.main([str(run), *extra])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and len(err.splitlines()) == 1 and culprit in err, err
