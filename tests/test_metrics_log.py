"""Metrics files that grow by appending: one file per chunk, read back as one."""

import numpy as np
import pytest

from tests.options import DENSE_ADAM
from train import dqn
from train.run import driver, io, metrics_log, rundir

TINY = ["--preset", "tiny", "--episode-length", "20", "--no-plot", "--no-progress", *DENSE_ADAM]
RUN = [*TINY, "--episodes", "3", "--chunk-episodes", "1", "--no-reference"]


def chunk(first: int, episodes: int, seeds: int = 2) -> dict[str, np.ndarray]:
    """Synthetic metrics whose values say which episode they belong to."""
    values = np.broadcast_to(
        np.arange(first, first + episodes, dtype=np.float32), (seeds, episodes)
    )
    return {"team_reward": values.copy(), "episode_reward": values[..., None].copy()}


def test_chunk_files_are_read_as_one_in_episode_order(tmp_path):
    for first in (4, 0, 2):  # written out of order, named by their first episode
        metrics_log.write_chunk(tmp_path, first, chunk(first, 2))
    metrics = metrics_log.load(tmp_path)
    np.testing.assert_array_equal(metrics["team_reward"][0], np.arange(6))
    assert metrics["episode_reward"].shape == (2, 6, 1)
    assert metrics_log.load(tmp_path, done=3)["team_reward"].shape == (2, 3)


def test_a_joined_file_and_the_chunks_it_covers_add_nothing_twice(tmp_path):
    metrics_log.write_chunk(tmp_path, 0, chunk(0, 2))
    metrics_log.write_chunk(tmp_path, 2, chunk(2, 2))
    io.atomic_write_npz(tmp_path / "metrics.npz", chunk(0, 3))  # an old run: one file
    metrics = metrics_log.load(tmp_path)
    np.testing.assert_array_equal(metrics["team_reward"][1], np.arange(4))
    metrics_log.join_into_one(tmp_path, metrics)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.npz"]
    np.testing.assert_array_equal(metrics_log.load(tmp_path)["team_reward"], metrics["team_reward"])


def test_missing_episodes_read_as_nan_and_are_reported(tmp_path):
    metrics_log.write_chunk(tmp_path, 2, chunk(2, 2))
    gaps = []
    metrics = metrics_log.load(tmp_path, done=6, on_gap=lambda a, b: gaps.append((a, b)))
    assert gaps == [(0, 1), (4, 5)]
    reward = metrics["team_reward"]
    assert np.isnan(reward[:, [0, 1, 4, 5]]).all()
    np.testing.assert_array_equal(reward[0, 2:4], [2, 3])


def test_a_folder_without_metrics_reads_as_none_or_is_refused(tmp_path):
    assert metrics_log.load(tmp_path, done=3) is None
    with pytest.raises(io.RunFileError, match="holds no metrics"):
        metrics_log.read(tmp_path)


def test_a_damaged_chunk_file_names_its_episodes(tmp_path):
    metrics_log.write_chunk(tmp_path, 0, chunk(0, 2))
    path = metrics_log.chunk_path(tmp_path, 2)
    metrics_log.write_chunk(tmp_path, 2, chunk(2, 2))
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(io.RunFileError, match=r"metrics\.000000002\.npz.*from episode 2"):
        metrics_log.load(tmp_path)


def test_the_run_folder_check_owns_the_chunk_files():
    assert rundir.RUN.owns("metrics.000000010.npz")
    assert not rundir.RUN.owns("metrics.10.npz") and not rundir.RUN.owns("metrics.thesis.npz")


def test_a_run_writes_one_file_per_chunk_and_joins_them_when_it_finishes(tmp_path):
    dqn.main([*RUN, "--out", str(tmp_path), "--name", "r", "--stop-after-chunks", "2"])
    run = tmp_path / "r"
    sizes = [p.stat().st_size for _, p in metrics_log.chunk_files(run)]
    assert len(sizes) == 2 and sizes[0] == sizes[1]  # a chunk's cost does not grow
    assert not (run / "metrics.npz").exists()
    dqn.main(["--resume", str(run), "--no-progress", "--no-plot", "--no-reference"])
    assert metrics_log.chunk_files(run) == []
    assert io.load_npz(run / "metrics.npz")["team_reward"].shape == (1, 3)


def test_a_run_of_the_old_layout_resumes_across_the_change(tmp_path):
    """Before chunk files, ``metrics.npz`` was rewritten whole after every chunk."""
    dqn.main([*RUN, "--out", str(tmp_path), "--name", "old", "--stop-after-chunks", "2"])
    dqn.main([*RUN, "--out", str(tmp_path), "--name", "straight"])
    old = tmp_path / "old"
    metrics_log.join_into_one(old, metrics_log.load(old))  # exactly the old layout
    assert [p.name for p in old.glob("metrics*")] == ["metrics.npz"]
    carry, metrics = driver.resume(old, progress=False)
    straight = io.load_npz(tmp_path / "straight" / "metrics.npz")
    for key, value in straight.items():
        np.testing.assert_array_equal(io.load_npz(old / "metrics.npz")[key], value, err_msg=key)
        np.testing.assert_array_equal(metrics[key], value, err_msg=key)
