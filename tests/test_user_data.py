"""Nothing a user saved is lost, and every bad input ends in one line (exit 2).

Every case goes through a command's ``main(argv)`` in this process and asserts the exit
code, a one-line message naming the culprit, no traceback, and that every file that
existed before is byte-identical afterwards. One tiny trained run is shared.
"""

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.options import DENSE_ADAM
from train import dqn, evaluate, study, sweep
from train.run import driver

TINY = ["--preset", "tiny", "--episode-length", "20", "--no-plot", "--no-progress", *DENSE_ADAM]
TINY_RUN = [*TINY, "--episodes", "2", "--chunk-episodes", "1", "--no-reference"]


def snapshot(root: Path) -> dict:
    """Every file under ``root`` and its bytes."""
    return {p: p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def refused(main, argv, capsys, *culprits, root=None) -> str:
    """Run ``main(argv)``: exit 2, one line naming every culprit, ``root`` left unchanged."""
    before = snapshot(root) if root is not None else None
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    for culprit in culprits:
        assert culprit in err, (culprit, err)
    if root is not None:
        assert snapshot(root) == before
    return err


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    dqn.main([*TINY_RUN, "--out", str(out), "--name", "run"])
    return out / "run"


@pytest.fixture
def run(trained, tmp_path):
    """A fresh copy of the shared run, inside its own ``--out``."""
    return Path(shutil.copytree(trained, tmp_path / "out" / "run"))


@pytest.fixture
def thesis(tmp_path):
    """A folder of the user's own that is not a run."""
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("the work of a year")
    (folder / "data").mkdir()
    (folder / "data" / "measurements.csv").write_text("1,2,3")
    return folder


# --- --overwrite, --name and --out -------------------------------------------------------


def test_overwrite_never_deletes_a_folder_that_is_not_a_run(thesis, capsys):
    out = ["--out", str(thesis.parent)]
    refused(
        dqn.main,
        [*TINY_RUN, *out, "--name", "thesis", "--overwrite"],
        capsys,
        "--overwrite replaces only",
        "thesis",
        root=thesis.parent,
    )
    refused(
        dqn.main,
        [*TINY_RUN, "--out", str(thesis), "--name", ".", "--overwrite"],
        capsys,
        "--name '.'",
        root=thesis.parent,
    )


def test_a_late_error_never_deletes_the_run_it_would_replace(run, capsys):
    argv = [*TINY, "--episodes", "4", "--chunk-episodes", "3", "--no-reference"]
    argv += ["--out", str(run.parent), "--name", "run", "--overwrite"]
    refused(dqn.main, argv, capsys, "chunk_episodes=3", root=run.parent)


def test_overwrite_refuses_a_run_that_holds_a_users_file(run, capsys):
    (run / "notes.txt").write_text("mine")
    argv = [*TINY_RUN, "--out", str(run.parent), "--name", "run", "--overwrite"]
    refused(dqn.main, argv, capsys, "notes.txt", root=run.parent)


def test_overwrite_replaces_a_run_and_leaves_nothing_else(run, capsys):
    (run / "metrics.npz").write_bytes(b"old")
    argv = [*TINY_RUN, "--out", str(run.parent), "--name", "run", "--overwrite"]
    dqn.main(argv)
    assert sorted(p.name for p in run.parent.iterdir()) == ["run"]  # no renamed leftover
    assert (run / "metrics.npz").read_bytes() != b"old"


@pytest.mark.parametrize("mine", [".my.notes.tmp", "episode-seed7.png", ".notes.txt.ab12cd34.tmp"])
def test_overwrite_matches_no_pattern_of_a_users_file(run, mine, capsys):
    """A file is the run's own by name, chunk number, or the ledger: nothing else matches."""
    (run / mine).write_text("mine")
    argv = [*TINY_RUN, "--out", str(run.parent), "--name", "run", "--overwrite"]
    refused(dqn.main, argv, capsys, mine, root=run.parent)


def test_overwrite_replaces_what_the_ledger_and_an_interrupted_write_name(run):
    from train.run import rundir

    rundir.record_owned(run, "episode-seed0.gif", "episode-seed0.png")
    for name in ("episode-seed0.gif", "episode-seed0.png", ".manifest.json.ab12cd34.tmp"):
        (run / name).write_text("the project's")
    dqn.main([*TINY_RUN, "--out", str(run.parent), "--name", "run", "--overwrite"])
    assert not (run / "episode-seed0.gif").exists()
    assert not (run / ".manifest.json.ab12cd34.tmp").exists()
    assert (run / "manifest.json").exists()


def test_overwrite_through_a_symlink_replaces_the_run_it_points_to(run, tmp_path, capsys):
    links = tmp_path / "links"
    links.mkdir()
    (links / "latest").symlink_to(run)
    (run / "metrics.npz").write_bytes(b"old")
    dqn.main([*TINY_RUN, "--out", str(links), "--name", "latest", "--overwrite"])
    assert (links / "latest").is_symlink() and (links / "latest").resolve() == run.resolve()
    assert (run / "manifest.json").exists() and (run / "metrics.npz").read_bytes() != b"old"
    assert sorted(p.name for p in run.parent.iterdir()) == ["run"]  # no renamed leftover
    (run / "notes.txt").write_text("mine")  # the target's user file still stops it
    argv = [*TINY_RUN, "--out", str(links), "--name", "latest", "--overwrite"]
    refused(dqn.main, argv, capsys, "notes.txt", root=run.parent)
    (links / "dangling").symlink_to(tmp_path / "nowhere")
    argv = [*TINY_RUN, "--out", str(links), "--name", "dangling", "--overwrite"]
    refused(dqn.main, argv, capsys, "symlink to nothing", root=links)


@pytest.mark.parametrize("name", ["../escaped", "/tmp/absolute", "..", "a/b", "x" * 300, ""])
def test_name_is_a_plain_directory_name(name, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    refused(
        dqn.main, [*TINY_RUN, "--out", str(out), "--name", name], capsys, "--name", root=tmp_path
    )
    assert not (tmp_path / "escaped").exists()


def test_out_must_be_a_writable_directory(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    refused(
        dqn.main,
        [*TINY_RUN, "--out", str(afile), "--name", "r"],
        capsys,
        "--out",
        "is a file",
        root=tmp_path,
    )
    refused(
        dqn.main,
        [*TINY_RUN, "--out", str(afile / "sub"), "--name", "r"],
        capsys,
        "--out",
        root=tmp_path,
    )


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only directory")
def test_out_read_only_is_refused(tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        refused(dqn.main, [*TINY_RUN, "--out", str(out), "--name", "r"], capsys, "not writable")
    finally:
        out.chmod(0o755)


@pytest.mark.parametrize(
    "flags, culprit",
    [
        (["--episodes", "4", "--chunk-episodes", "3"], "chunk_episodes=3"),
        (["--seed", "18446744073709551616"], "seed=18446744073709551616"),
        (["--seed", "-1"], "seed=-1"),
        (["--episode-length", "3000000000"], "episode_length=3000000000"),
        (["--antennas", "inf"], "num_antennas=inf"),
        (["--antennas", "nan"], "num_antennas=nan"),
        (["--noise-w", "-1"], "noise_w=-1.0"),
        (["--p-max-w", "0.001"], "p_max_w=0.001"),
        (["--lattice-spacing", "0.01"], "lattice_spacing_m=0.01"),
        (["--eps-decay", "inf"], "eps_decay=inf"),
        (["--devices", "foo"], "--devices foo"),
        (["--buffer-size", "1000000000"], "buffer_size=1000000000"),
        (["--pilots", "11"], "num_pilots=11"),
    ],
)
def test_bad_input_is_refused_before_the_directory_exists(flags, culprit, tmp_path, capsys):
    argv = [*TINY, "--no-reference", "--out", str(tmp_path), "--name", "r", *flags]
    if "--episodes" not in flags:
        argv += ["--episodes", "2", "--chunk-episodes", "1"]
    refused(dqn.main, argv, capsys, culprit, root=tmp_path)
    assert not (tmp_path / "r").exists()


def test_every_physical_constant_is_a_flag():
    """``--noise-w`` and the other EnvParams scalars set ``DQNConfig.physics``."""
    args = dqn.build_parser().parse_args(
        ["--preset", "tiny", "--noise-w", "1e-9", "--antennas", "64", "--height-m", "50"]
    )
    config = dqn.config_from_args(args)
    assert config.physical == {"height_m": 50.0, "noise_w": 1e-9, "num_antennas": 64.0}


@pytest.mark.parametrize("index", ["5", "-1"])
def test_a_study_worker_index_out_of_range_is_one_line(index, tmp_path, capsys):
    argv = ["--workers", "2", "--worker-index", index, "--partial", str(tmp_path / "p.json")]
    refused(study.main, argv, capsys, "--worker-index", root=tmp_path)


def test_sweep_and_study_keep_the_same_rules(thesis, capsys):
    out = ["--out", str(thesis.parent), "--name", "thesis", "--overwrite"]
    argv = ["--axis", "antennas", "--values", "64", "--preset", "tiny", "--seeds", "1", *out]
    refused(sweep.main, argv, capsys, "train.sweep", root=thesis.parent)
    refused(
        sweep.main,
        [*argv[:-5], "--out", str(thesis), "--name", "../x"],
        capsys,
        "--name",
        root=thesis.parent,
    )
    refused(
        sweep.main,
        ["--axis", "antennas", "--values", "inf", "--preset", "tiny", "--out", str(thesis)],
        capsys,
        "num_antennas=inf",
        root=thesis.parent,
    )
    refused(
        sweep.main,
        [*argv[:-5], "--out", str(thesis / "chapter1.tex")],
        capsys,
        "is a file",
        root=thesis.parent,
    )
    argv = ["--parts", "collapse", "--seeds", "1", "--episodes", "2", *out]
    refused(study.main, argv, capsys, "train.study", root=thesis.parent)


# --- --resume ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "flags, culprits",
    [
        (["--seeds", "3"], ["--seeds 3", "num_seeds=1"]),
        (["--hidden-size", "7"], ["--hidden-size 7", "hidden_size=64"]),
        (["--double-dqn"], ["--double-dqn True", "double_dqn=False"]),
        (["--name", "other"], ["--name"]),
        (["--episodes", "1"], ["--episodes 1"]),
        (["--episodes", "3", "--chunk-episodes", "1"], []),  # 3 is fine, chunk is not a flag
    ],
)
def test_resume_refuses_flags_that_contradict_the_run(run, flags, culprits, capsys):
    argv = ["--resume", str(run), "--no-progress", "--no-plot", "--no-reference", *flags]
    if not culprits:
        dqn.main(argv)  # an extension to 3 episodes with the run's own chunk
        return
    refused(dqn.main, argv, capsys, *culprits, root=run.parent)


def test_an_extended_run_equals_the_longer_run_from_the_start(run, tmp_path):
    dqn.main(
        ["--resume", str(run), "--episodes", "4", "--no-progress", "--no-plot", "--no-reference"]
    )
    argv = [*TINY, "--episodes", "4", "--chunk-episodes", "1", "--no-reference"]
    dqn.main([*argv, "--out", str(tmp_path), "--name", "long"])
    extended = np.load(run / "metrics.npz")
    straight = np.load(tmp_path / "long" / "metrics.npz")
    for key in straight.files:
        np.testing.assert_array_equal(extended[key], straight[key], err_msg=key)
    assert (run / "params.msgpack").read_bytes() == (
        tmp_path / "long" / "params.msgpack"
    ).read_bytes()


def test_resume_of_a_file_or_a_folder_that_is_not_a_run(thesis, capsys):
    refused(
        dqn.main,
        ["--resume", str(thesis / "chapter1.tex")],
        capsys,
        "chapter1.tex",
        "is a file",
        root=thesis,
    )
    refused(
        dqn.main, ["--resume", str(thesis)], capsys, "manifest.json", "does not exist", root=thesis
    )


# --- damaged files -------------------------------------------------------------------------

RESUME = ["--no-progress", "--no-plot", "--no-reference"]


def refused_resume(run: Path, capsys, *culprits) -> str:
    return refused(dqn.main, ["--resume", str(run), *RESUME], capsys, *culprits, root=run.parent)


def _damage(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_a_damaged_checkpoint_resumes_from_the_previous_one(run, capsys):
    _damage(run / "checkpoint.npz")
    prev = (run / "checkpoint.prev.npz").read_bytes()
    argv = ["--resume", str(run), "--episodes", "3", *RESUME]
    dqn.main([*argv, "--stop-after-chunks", "1"])
    assert "resuming from" in capsys.readouterr().err
    assert (run / "checkpoint.prev.npz").read_bytes() == prev  # the good one was kept
    assert int(np.load(run / "checkpoint.npz")[".episode"].ravel()[0]) == 2
    dqn.main(argv)
    assert np.load(run / "metrics.npz")["team_reward"].shape[1] == 3


def test_two_damaged_checkpoints_say_the_state_is_lost(run, capsys):
    _damage(run / "checkpoint.npz")
    _damage(run / "checkpoint.prev.npz")
    err = refused_resume(run, capsys, "checkpoint.prev.npz", "lost")
    assert "cp " not in err


def test_a_damaged_metrics_file_says_what_is_lost_and_the_way_on(run, capsys):
    _damage(run / "metrics.npz")
    refused_resume(run, capsys, "metrics.npz", "are lost")
    (run / "metrics.npz").rename(run.parent / "metrics.damaged.npz")
    dqn.main(["--resume", str(run), "--episodes", "3", *RESUME])
    reward = np.load(run / "metrics.npz")["team_reward"]
    assert np.isnan(reward[:, :2]).all() and np.isfinite(reward[:, 2]).all()


def test_a_damaged_benchmarks_file_is_recomputed(run, capsys):
    (run / "benchmarks.json").write_text("{")
    dqn.main(["--resume", str(run), "--no-progress", "--no-plot"])
    assert "recomputing" in capsys.readouterr().err
    assert "relaxed_interference_free_per_step" in (run / "benchmarks.json").read_text()


def test_a_resume_keeps_the_references_it_recomputes_before_it_trains(run, monkeypatch):
    """So that a run stopped again (a signal, a kill) never recomputes them on resume."""
    (run / "benchmarks.json").unlink(missing_ok=True)
    resume, seen = driver.resume, []

    def watched(run_dir, *args, **kwargs):
        seen.append((Path(run_dir) / "benchmarks.json").exists())
        return resume(run_dir, *args, **kwargs)

    monkeypatch.setattr(driver, "resume", watched)
    dqn.main(["--resume", str(run), "--no-progress", "--no-plot"])
    assert seen == [True]


@pytest.mark.parametrize(
    "text, culprit",
    [
        ('{"config": {', "manifest.json is damaged"),
        ('{"config": {}, "base_seed": 0, "num_seeds": "2"}', "num_seeds='2'"),
        ('{"config": {}, "base_seed": 0}', "num_seeds=None"),
    ],
)
def test_a_bad_manifest_is_named(run, text, culprit, capsys):
    (run / "manifest.json").write_text(text)
    refused(dqn.main, ["--resume", str(run), *RESUME], capsys, culprit, root=run.parent)
    refused(evaluate.main, [str(run)], capsys, culprit, root=run.parent)


# --- train.evaluate and figures.figure1 -----------------------------------------------------


def test_evaluate_names_what_is_wrong(run, thesis, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    refused(evaluate.main, [str(empty)], capsys, "manifest.json", root=tmp_path)
    refused(evaluate.main, [str(thesis)], capsys, "manifest.json", root=tmp_path)
    refused(evaluate.main, [str(run), "--episodes", "0"], capsys, "--episodes 0", root=tmp_path)
    _damage(run / "params.msgpack")
    refused(evaluate.main, [str(run)], capsys, "params.msgpack is damaged", root=tmp_path)
    (run / "params.msgpack").unlink()
    for name in ("checkpoint.npz", "checkpoint.prev.npz"):
        (run / name).unlink()
    refused(
        evaluate.main,
        [str(run)],
        capsys,
        "neither params.msgpack nor checkpoint.npz",
        root=tmp_path,
    )


def test_figure1_names_what_is_wrong(run, thesis, capsys):
    pytest.importorskip("matplotlib")
    from figures import figure1

    refused(figure1.main, [str(thesis)], capsys, "manifest.json", root=thesis.parent)
    for window in ("0", "-5"):
        refused(
            figure1.main,
            [str(run), "--window", window],
            capsys,
            f"--window {window}",
            root=run.parent,
        )
    (run / "metrics.npz").unlink()
    refused(figure1.main, [str(run)], capsys, "metrics.npz", root=run.parent)


def test_python_m_jaxuav_names_a_bad_flag(capsys):
    from jaxuav.__main__ import main

    refused(main, ["--envs", "0"], capsys, "--envs 0")
    refused(main, ["--seed", "-3"], capsys, "--seed -3")


# --- the library refuses what it cannot mean -------------------------------------------------


def _env():
    import jax

    import jaxuav

    cfg = jaxuav.EnvConfig()
    params = jaxuav.default_params(cfg, jax.random.key(0))
    _, state = jaxuav.reset(jax.random.key(1), params, cfg)
    return cfg, params, state


@pytest.mark.parametrize("action", [np.array([4.9, 0.0]), np.array([np.nan, 1.0]), [True, False]])
def test_a_non_integer_action_raises_naming_its_dtype(action):
    import jax

    import jaxuav

    cfg, params, state = _env()
    with pytest.raises(TypeError, match="action has dtype"):
        jaxuav.step(jax.random.key(2), state, action, params, cfg)
    with pytest.raises(TypeError, match="dtype float32"):  # at trace time under jit
        jax.jit(lambda a: jaxuav.step(jax.random.key(2), state, a, params, cfg))(
            np.asarray(action, np.float32)
        )


@pytest.mark.parametrize(
    "action",
    [
        np.array([2**32 + 4, 2**32 + 4], np.int64),
        np.array([2**32 + 4, 2**32 + 4], np.uint64),
        np.array([-(2**32) + 4, 12], np.int64),
        np.array([2**31 + 4, 99], np.uint32),
    ],
)
def test_an_out_of_range_integer_action_is_a_no_op_without_wrap_around(action):
    import jax

    import jaxuav

    cfg, params, state = _env()
    noop = np.array([cfg.num_actions, cfg.num_actions], np.int32)
    want = jaxuav.step(jax.random.key(2), state, noop, params, cfg)[1]
    got = jaxuav.step(jax.random.key(2), state, action, params, cfg)[1]
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(a, b)


def test_jaxmarl_adapter_names_a_missing_agent_and_does_not_wrap():
    import jax

    from jaxuav.wrappers.jaxmarl_env import JaxMARLEnv

    env = JaxMARLEnv()
    _, state = env.reset(jax.random.key(0))
    with pytest.raises(KeyError, match="no entry for agent 'uav_1'"):
        env.step_env(jax.random.key(1), state, {"uav_0": 0})
    big = {agent: np.int64(2**32 + 4) for agent in env.agents}
    noop = {agent: np.int32(env.cfg.num_actions) for agent in env.agents}
    got = env.step_env(jax.random.key(1), state, big)[1]
    want = env.step_env(jax.random.key(1), state, noop)[1]
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", [-0.1, np.nan])
def test_sinr_refuses_a_negative_or_nan_concrete_power(bad):
    import jax.numpy as jnp

    import jaxuav

    cfg, params, _ = _env()
    uav = jnp.array([[0.0, 0.0], [500.0, 500.0]])
    power = jnp.array([[0.5, bad], [0.0, 0.2]])
    with pytest.raises(ValueError, match="power_w has the entry"):
        jaxuav.sinr(uav, params.user_xy_m, power, params)


@pytest.mark.parametrize("schedule", ["exponential", "linear"])
@pytest.mark.parametrize("decay", [0.0, 1e-12, 3.0e38])
def test_every_accepted_schedule_gives_a_finite_epsilon(schedule, decay):
    import jax.numpy as jnp

    from train.algos.dqn import epsilon
    from train.config import preset

    config = preset("tiny", eps_decay=decay, eps_schedule=schedule)
    steps = jnp.array([0, 1, config.total_steps], jnp.int32)
    eps = np.asarray(epsilon(config, steps))
    assert np.all(np.isfinite(eps)) and np.all((eps >= 0) & (eps <= 1)), eps
    with pytest.raises(ValueError, match="eps_decay"):
        preset("tiny", eps_decay=float("inf"), eps_schedule=schedule)


def test_the_summary_leads_with_the_best_feasible_value(capsys):
    summary = {
        "final_mean_reward_per_step_per_seed": [18.0],
        "final_window_episodes": 50,
        "fraction_of_relaxed_per_seed": [0.5],
        "fraction_of_exact_per_seed": [0.9],
        "fraction_of_best_response_per_seed": [0.9],
    }
    dqn.print_seeds(summary, 100)
    line = capsys.readouterr().out
    assert line.index("90.0 % of the exact lattice optimum") < line.index("50.0 % of the relaxed")
    assert "best response" not in line  # named only where the exact optimum is not known
