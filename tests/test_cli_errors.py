"""Bad input ends in a one-line error naming the field or file, exit status 2, nothing written."""

import os
import stat

import numpy as np
import pytest

from tests.options import DENSE_ADAM
from train import dqn as cli
from train.run import driver, io

TINY = ["--preset", "tiny", "--episodes", "2", "--chunk-episodes", "1", "--episode-length", "20"]


def run_cli(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    "flags, field",
    [(["--seeds", "0"], "seeds=0"), (["--episodes", "-5"], "num_episodes=-5")],
)
def test_bad_numbers_are_refused_before_anything_is_written(flags, field, tmp_path, capsys):
    err = run_cli(["--preset", "tiny", "--out", str(tmp_path), "--name", "r", *flags], capsys)
    assert field in err and "out of range: allowed" in err
    assert not (tmp_path / "r").exists()


def test_resume_of_a_missing_directory(tmp_path, capsys):
    err = run_cli(["--resume", str(tmp_path / "does-not-exist")], capsys)
    assert "does-not-exist" in err and "does not exist" in err


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    cli.main(
        [*TINY, "--out", str(out), "--name", "run", "--no-plot", "--no-progress", "--no-reference"]
        + DENSE_ADAM  # the run files are the subject here, not the optimiser
    )
    return out / "run"


def test_run_files_honour_the_umask(finished_run):
    mask = os.umask(0)
    os.umask(mask)
    for name in ("manifest.json", "metrics.npz", "checkpoint.npz", "params.msgpack"):
        mode = stat.S_IMODE(os.stat(finished_run / name).st_mode)
        assert mode == 0o666 & ~mask, (name, oct(mode))


def test_previous_checkpoint_is_kept(finished_run):
    prev = io.load_npz(finished_run / "checkpoint.prev.npz")
    latest = io.load_npz(finished_run / "checkpoint.npz")
    assert int(np.asarray(prev[".episode"]).ravel()[0]) == 1
    assert int(np.asarray(latest[".episode"]).ravel()[0]) == 2


def test_checkpoint_keys_are_named_and_versioned(finished_run):
    arrays = io.load_npz(finished_run / "checkpoint.npz")
    assert int(arrays["__format__"]) == io.CHECKPOINT_FORMAT
    assert ".params['params']['input']['kernel']" in arrays
    config, manifest = driver.load_run(finished_run)
    template = driver.carry_template(config, manifest["num_seeds"])
    renamed = dict(arrays)
    renamed[".params['params']['hidden']['kernel']"] = renamed.pop(
        ".params['params']['input']['kernel']"
    )
    with pytest.raises(io.RunFileError, match="does not match"):
        io.arrays_to_tree(template, renamed)
    old = {k: v for k, v in arrays.items() if k != "__format__"}
    with pytest.raises(io.RunFileError, match="format 1"):
        io.arrays_to_tree(template, old)


def _copy_run(src, dst):
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def test_damaged_manifest_names_the_file(finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "run")
    (run / "manifest.json").write_text('{"config": {')
    err = run_cli(["--resume", str(run)], capsys)
    assert "manifest.json is damaged" in err


def test_a_run_too_large_for_memory_is_refused(tmp_path, capsys):
    # 5 m lattice: 10 201 cells x 8 users x 6 pilots x 6 levels = 2.9 M one-hot rows.
    flags = ["--preset", "quick", "--uavs", "2", "--users", "8", "--pilots", "6"]
    flags += ["--levels", "5", "--lattice-spacing", "5", "--no-reference"]
    err = run_cli([*flags, "--out", str(tmp_path), "--name", "big"], capsys)
    assert "GiB" in err and "obs_mode='features'" in err and "hidden_size" in err
    assert not (tmp_path / "big").exists()


def test_memory_estimate_is_the_carry_size():
    from train.config import preset

    cfg = preset("tiny")
    size = driver.check_memory(cfg, 2)
    rows = cfg.env.num_states * cfg.hidden_size
    assert size > 2 * cfg.env.num_uavs * 4 * rows * 4  # weights, 2 moments, target; float32
    with pytest.raises(ValueError, match="fewer seeds"):
        driver.check_memory(cfg, 2, limit_bytes=size)


def _two_agents_lazy_state():
    """``(one agent's params, the lazy Adam state of two such agents)``: 4 rows, width 3."""
    import jax

    from train.optim.lazy_adam import LazyAdam

    one = {
        "params": {
            "input": {"kernel": np.zeros((4, 3)), "bias": np.zeros(3)},
            "output": {"kernel": np.zeros((3, 2)), "bias": np.zeros(2)},
        }
    }
    params = jax.tree.map(lambda x: np.stack([x, x]), one)
    return one, jax.vmap(LazyAdam(1e-3).init)(params)


def test_a_format_2_lazy_adam_checkpoint_is_migrated():
    # Format 2 kept the lazy Adam's head moments as a tree; format 3 ravels them.
    import jax
    import optax
    from jax.flatten_util import ravel_pytree

    from train.optim.lazy_adam import _head_of

    one, state = _two_agents_lazy_state()
    size = 3 + 3 * 2 + 2
    mu = np.arange(2 * size, dtype=np.float32).reshape(2, size)
    nu = mu + 100
    as_tree = jax.vmap(ravel_pytree(_head_of(one))[1])
    adam, empty = state.head
    old_head = (optax.ScaleByAdamState(adam.count, as_tree(mu), as_tree(nu)), empty)
    arrays = io.tree_to_arrays({"opt_state": state._replace(head=old_head)})
    arrays["__format__"] = np.asarray(2)
    template = {"opt_state": state}
    assert set(io.tree_to_arrays(template)) != set(arrays)  # the layouts do differ
    restored = io.arrays_to_tree(template, arrays)["opt_state"]
    np.testing.assert_array_equal(restored.head[0].mu, mu)
    np.testing.assert_array_equal(restored.head[0].nu, nu)
    np.testing.assert_array_equal(restored.rows.mu, state.rows.mu)


def test_a_format_3_lazy_adam_checkpoint_gains_its_drawn_rows():
    # Format 3 had no record of the rows minibatches drew; it is rebuilt from the moments.
    _, state = _two_agents_lazy_state()
    mu = np.zeros((2, 4, 3), np.float32)
    mu[0, 2, 1], mu[1, 0, 0], mu[1, 3, 2] = 0.5, -0.5, 0.25
    state = state._replace(rows=state.rows._replace(mu=mu, nu=mu * mu))
    arrays = io.tree_to_arrays({"opt_state": state})
    arrays = {k: v for k, v in arrays.items() if ".drawn." not in k}
    arrays["__format__"] = np.asarray(3)
    restored = io.arrays_to_tree({"opt_state": state}, arrays)["opt_state"]
    assert restored.drawn.count.tolist() == [1, 2]
    assert restored.drawn.order.tolist() == [[2, 4, 4, 4], [0, 3, 4, 4]]
    np.testing.assert_array_equal(restored.rows.mu, mu)
