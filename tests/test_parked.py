"""figures.parked: the share of training episodes each drone ended on its start point."""

import json

import numpy as np
import pytest

from figures import parked
from train.config import preset
from train.run import io


def test_parked_share_by_hand():
    start = np.array([[0.0, 0.0], [500.0, 500.0]])
    final = np.zeros((2, 4, 2, 2))  # [seeds, episodes, drones, xy]
    final[:, :, 1] = [500.0, 500.0]  # drone 1 never leaves its corner...
    final[0, 3, 1] = [450.0, 500.0]  # ...except at seed 0's last episode
    final[:, 1:, 0] = [50.0, 0.0]  # drone 0 leaves after the first episode
    share = parked.parked_share(final, start, window=2)
    np.testing.assert_allclose(share, [[0.5, 0.0], [1.0, 0.75]])
    with pytest.raises(ValueError, match="window=5 is out of range"):
        parked.parked_share(final, start, window=5)


def _run(path, start="corners"):
    path.mkdir()
    config = preset("quick", env_overrides={"start": start})  # starts (0, 0), (500, 500)
    final = np.zeros((1, 6, 2, 2), np.float32)  # both drones at (0, 0) after every episode
    io.atomic_write_npz(path / "metrics.npz", {"final_uav_xy_m": final})
    manifest = {"config": config.to_dict(), "num_seeds": 1, "base_seed": 0}
    (path / "manifest.json").write_text(json.dumps(manifest))
    return path


def test_the_cli_reads_the_start_points_of_the_run(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    run = _run(tmp_path / "run")
    table = parked.main([str(run), "--window", "3", "--out", str(tmp_path / "p.png")])
    # Both drones end every episode at (0, 0): drone 0's start, not drone 1's.
    assert table.splitlines()[2:] == ["| run | 0 | 100 % | 100 % |", "| run | 1 | 0 % | 0 % |"]
    assert (tmp_path / "p.png").stat().st_size > 5_000


def test_bad_input_is_one_line(tmp_path, capsys):
    run = _run(tmp_path / "random", start="random")
    with pytest.raises(SystemExit) as exit_:
        parked.main([str(run)])
    assert exit_.value.code == 2
    assert "start at random points" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parked.main([str(_run(tmp_path / "short")), "--window", "7"])
    assert "window=7 is out of range" in capsys.readouterr().err
