"""``python -m train.sweep``: vmapped params axes equal per-point runs; bounds are ordered."""

import numpy as np
import pytest

from figures.sweep import read_csv as read_sweep_csv
from tests.options import DENSE_ADAM
from train import sweep


def _args(tmp_path, *extra):
    base = ["--preset", "tiny", "--episodes", "8", "--seeds", "2", "--episode-length", "20"]
    base += ["--out", str(tmp_path), *DENSE_ADAM]
    return sweep.build_parser().parse_args([*base, *extra])


def test_params_axis_in_one_program_equals_each_point_alone(tmp_path):
    args = _args(tmp_path, "--axis", "antennas", "--values", "10", "100")
    points = sweep.build_points(args)
    together = sweep.train_and_play(points, num_seeds=2, base_seed=0)
    # The second point alone (a program of its own): the vmap over params kept it apart.
    alone = sweep.train_and_play(points[1:], 2, 0)
    np.testing.assert_allclose(together[1:], alone, rtol=1e-6)
    assert not np.allclose(together[0], together[1])  # the points differ
    assert together.shape == (2, 2) and np.all(np.isfinite(together))


def test_sweep_writes_csv_and_figure_with_ordered_bounds(tmp_path):
    rows = sweep.main(
        ["--preset", "tiny", "--episodes", "8", "--seeds", "2", "--episode-length", "20"]
        + ["--out", str(tmp_path), "--axis", "users", "--values", "1", "2", "--name", "users"]
        + DENSE_ADAM
    )
    out = tmp_path / "users"
    assert (out / "sweep.png").stat().st_size > 0 and (out / "sweep.json").exists()
    table = read_sweep_csv(out / "sweep.csv")
    assert [r["num_users"] for r in table] == [1.0, 2.0]
    for row, written in zip(rows, table, strict=True):
        bound = row["relaxed_interference_free"]
        exact = row["exact_lattice"]
        assert exact is not None  # tiny sizes enumerate
        np.testing.assert_allclose(written["exact_lattice"], exact, rtol=1e-6)
        # Upper bound >= exact optimum >= every feasible policy's value.
        assert bound >= exact - 1e-4
        for name in ("best_response", "gradient_ascent", "dqn_greedy_max"):
            assert row[name] <= exact + 1e-4, name
        assert row["dqn_greedy_min"] <= row["dqn_greedy_mean"] <= row["dqn_greedy_max"]
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(
            ["--preset", "tiny", "--out", str(tmp_path), "--axis", "users"]
            + ["--values", "1", "--name", "users"]
        )
    assert exit_info.value.code == 2


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--axis", "pilots", "--values", "1.5"], "pilots=1.5 is out of range"),
        (["--axis", "antennas", "--values", "1"], "num_antennas=1.0 is out of range"),
        (["--axis", "noise_w", "--values", "-1"], "noise_w"),
    ],
)
def test_bad_sweep_values_are_refused_before_any_work(tmp_path, extra, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["--preset", "tiny", "--out", str(tmp_path), *extra])
    assert exit_info.value.code == 2 and message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
