"""``train.evaluate RUN --drops N``: every seed on held-out drops, each against its optimum."""

import json

import numpy as np
import pytest

import jaxuav
from jaxuav import optimum
from tests.options import DENSE_ADAM
from train import dqn, evaluate

RUN = ["--preset", "tiny", "--uavs", "2", "--users", "2", "--pilots", "2", "--levels", "2"]
RUN += ["--lattice-spacing", "125", "--obs-mode", "relative", "--user-drops", "per_episode"]
RUN += ["--seeds", "2", "--episodes", "2", "--chunk-episodes", "2", "--episode-length", "20"]
RUN += ["--no-plot", "--no-progress"]  # references asked for, and refused: see below
RUN += DENSE_ADAM  # the evaluation over drops is the subject, not the optimiser


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    dqn.main([*RUN, "--out", str(out), "--name", "r"])
    return out / "r"


def test_every_seed_on_every_drop_against_that_drops_exact_optimum(run):
    # One drop's references would mislabel a run over drops: train.dqn writes none.
    assert not (run / "benchmarks.json").exists() and (run / "params.msgpack").exists()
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


def test_the_drops_figure_and_table_from_a_written_result(run, tmp_path, capsys):
    figures = pytest.importorskip("figures.drops")
    out = tmp_path / "heldout.json"
    result = evaluate.main([str(run), "--drops", "4", "--drops-seed", "7", "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(result))
    learned = np.asarray(result["greedy_final_uav_xy_m_per_drop"])
    best = np.asarray(result["reference_uav_xy_m_per_drop"])
    assert learned.shape == (2, 4, 2, 2) and best.shape == (4, 2, 2)
    assert ((learned >= 0) & (learned <= result["area_m"])).all()
    capsys.readouterr()
    png = figures.main([str(out), "--seed", "1", "--table"])
    assert png == out.with_suffix(".png") and png.stat().st_size > 0
    table = capsys.readouterr().out
    fraction = np.asarray(result["greedy_final_fraction_per_drop"])
    assert f"| all | {100 * fraction.mean():.1f} % | {100 * fraction.min():.1f} % |" in table
    assert figures.three_drops(np.array([0.5, 0.9, 0.1, 0.7])) == [2, 3, 1]
    with pytest.raises(SystemExit) as exit_info:  # an existing file is never replaced
        evaluate.main([str(run), "--drops", "4", "--out", str(out)])
    assert exit_info.value.code == 2 and f"--out {out}" in capsys.readouterr().err


def test_the_any_drop_preset_is_tuned_over_drops_with_users_in_view():
    from train.config import preset

    tuned, any_drop = preset("tuned"), preset("any-drop")
    changed = {k for k, v in any_drop.to_dict().items() if k != "env" and v != tuned.to_dict()[k]}
    env = {k for k, v in any_drop.env.__dict__.items() if v != getattr(tuned.env, k)}
    assert changed == {"batch_size", "shaping_weight", "team_spirit"}
    assert env == {"users", "obs_mode"}
    assert (any_drop.env.users, any_drop.env.obs_mode) == ("per_episode", "relative")
    assert (any_drop.learner, any_drop.shaping_weight, any_drop.team_spirit) == ("iql", 100.0, 0.9)
    parsed = dqn.config_from_args(dqn.build_parser().parse_args(["--preset", "any-drop"]))
    assert parsed == any_drop
