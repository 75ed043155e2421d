"""``python -m train.study``: its plan, and a small end-to-end run with its files."""

import csv
import math

import numpy as np
import pytest

from train import study
from train.algos.dqn import epsilon


def _args(*extra):
    return study.build_parser().parse_args(list(extra))


def test_plan_covers_every_variant_configuration_and_memory():
    runs = study.plan(_args())
    parts = [r.part for r in runs]
    assert parts.count("variants") == len(study.VARIANTS)
    assert parts.count("harder") == len(study.HARDER) * len(study.HARDER_VARIANTS)
    assert parts.count("collapse") == len(study.COLLAPSE_BUFFERS)
    by_name = {(r.part, r.configuration, r.variant): r.config for r in runs}
    paper = by_name[("variants", "paper_2x2x2", "paper_learner")]
    assert not paper.double_dqn and paper.n_step == 1 and paper.target_tau == 1.0
    assert by_name[("variants", "paper_2x2x2", "n_step_3")].n_step == 3
    assert by_name[("harder", "users_2_uav_1", "tuned")].env.num_uavs == 1
    assert by_name[("harder", "antennas_50", "paper_learner")].physical == {"num_antennas": 50.0}
    for buffer_size in study.COLLAPSE_BUFFERS:
        cfg = by_name[("collapse", "paper_schedule_compressed", f"buffer_{buffer_size}")]
        assert cfg.buffer_size == buffer_size
        # ε at the last step is the paper's at its episode 50 000.
        final = float(epsilon(cfg, np.float32(cfg.total_steps)))
        assert math.isclose(final, study.PAPER_FINAL_EPSILON, rel_tol=1e-3)
    assert math.isclose(study.PAPER_FINAL_EPSILON, 0.0175, rel_tol=1e-2)


def test_the_panel_is_on_drops_no_tuning_run_used():
    runs = study.plan(_args("--parts", "panel"))
    assert len(runs) == len(study.PANEL) * len(study.PANEL_VARIANTS)
    drops = {r.configuration: r.config.users_seed for r in runs}
    assert len(set(drops.values())) == len(study.PANEL)  # one drop per entry
    assert not set(drops.values()) & {0, 1, 2}  # the drops tuned and studied before
    by_name = {(r.configuration, r.variant): r.config for r in runs}
    vdn = by_name[("uav_3_users_6_pilots_4", "tuned_vdn")]
    assert vdn.learner == "vdn" and vdn.env.num_uavs == 3 and vdn.env.num_pilots == 4
    assert by_name[("paper_drop_11", "tuned")].learner == "iql"
    largest = by_name[("uav_4_users_8_pilots_6_levels_5", "tuned")].env
    assert (largest.num_uavs, largest.num_users, largest.num_pilots) == (4, 8, 6)
    assert largest.num_power_levels == 5 and largest.obs_mode == "features"
    assert "panel" not in {r.part for r in study.plan(_args())}  # asked for by name only
    index = study.variant_config("tuned_index", study.PANEL["paper_drop_12"])
    assert index == study.variant_config("tuned", {"users_seed": 12, "env": {"obs_mode": "index"}})


def test_the_ablation_takes_back_one_change_of_tuned_at_a_time():
    runs = {r.variant: r.config for r in study.plan(_args("--parts", "ablation"))}
    tuned = runs.pop("tuned")
    assert tuned.users_seed == study.ABLATION_DROP and len(runs) == 8
    quick = study.preset("quick")
    for name, config in runs.items():
        changed = {k for k, v in config.to_dict().items() if k != "env" and v != tuned.to_dict()[k]}
        changed |= {
            f"env.{k}" for k, v in config.env.__dict__.items() if v != getattr(tuned.env, k)
        }
        if name == "without_800_episodes":  # with ε decaying over the first half again
            assert config.num_episodes == quick.num_episodes
            assert config.eps_decay == pytest.approx(quick.eps_decay)
        else:
            assert len(changed) == 1, (name, changed)


def test_small_study_writes_csv_json_and_figure(tmp_path):
    pytest.importorskip("matplotlib")
    out = study.main(
        ["--seeds", "2", "--episodes", "2", "--episode-length", "20", "--out", str(tmp_path)]
        + ["--parts", "variants", "harder", "--variants", "features"]
        + ["--configurations", "users_2_uav_1", "--harder-variants", "tuned", "--name", "s"]
        + ["--workers", "2"]  # one run per worker process, merged back in plan order
    )
    directory = tmp_path / "s"
    assert (directory / "study.png").stat().st_size > 0
    assert sorted(p.name for p in directory.iterdir()) == ["study.csv", "study.json", "study.png"]
    with open(directory / "study.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["part"], r["variant"]) for r in rows] == [
        ("variants", "features"),
        ("variants", "features"),
        ("harder", "tuned"),
        ("harder", "tuned"),
    ]
    for row in rows:
        value = float(row["greedy_final_per_step"])
        reference = float(row["reference_per_step"])
        assert row["reference"] == "exact_lattice"  # these sizes enumerate
        assert 0 <= value <= reference * (1 + 1e-5)  # nothing beats the exact optimum
        assert math.isclose(float(row["greedy_final_fraction"]), value / reference, rel_tol=1e-5)
        relaxed = float(row["relaxed_per_step"])
        final_50 = float(row["final_50_mean_fraction"])
        assert math.isclose(
            float(row["final_50_mean_fraction_of_relaxed"]),
            final_50 * reference / relaxed,
            rel_tol=1e-5,
        )
        assert 0 <= float(row["greedy_episode_fraction_of_relaxed"]) <= 1 + 1e-5
    from figures.study import markdown_tables

    table = markdown_tables(directory / "study.json")
    assert "| paper_2x2x2 | features | 2 |" in table and "| users_2_uav_1 | tuned |" in table
    run = out["runs"][0]
    assert len(run["curve_fraction_mean"]) == 2
    assert np.all(np.asarray(run["curve_fraction_min"]) <= np.asarray(run["curve_fraction_max"]))
    with pytest.raises(SystemExit) as exit_info:  # never overwrites a finished study
        study.main(["--seeds", "1", "--episodes", "1", "--out", str(tmp_path), "--name", "s"])
    assert exit_info.value.code == 2


def test_bad_study_arguments_fail_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        study.main(["--seeds", "0", "--out", str(tmp_path)])
    assert exit_info.value.code == 2 and "seeds=0 is out of range" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_a_stopped_study_keeps_the_runs_it_finished(tmp_path, monkeypatch):
    runs = study.plan(_args("--parts", "variants", "--variants", "features", "tuned"))
    calls = []

    def measure(run, args, cache):
        if calls:
            raise KeyboardInterrupt  # stopped during the second run
        calls.append(run.variant)
        return [{"variant": run.variant}], {"variant": run.variant}

    monkeypatch.setattr(study, "measure", measure)
    partial = tmp_path / ".worker-0.json"
    with pytest.raises(KeyboardInterrupt):
        study.measure_each(runs, _args(), partial)
    import json

    assert json.loads(partial.read_text()) == [
        {"rows": [{"variant": "features"}], "record": {"variant": "features"}}
    ]


def test_a_command_line_run_is_measured_as_the_run_it_plans(tmp_path, capsys):
    from train import dqn
    from train.evaluate import evaluate

    run_dir = tmp_path / "cli"
    dqn.main(
        ["--preset", "tuned", "--learner", "vdn", "--users-seed", "11", "--seeds", "2"]
        + ["--seed", "1000", "--episodes", "2", "--chunk-episodes", "2", "--episode-length"]
        + ["20", "--devices", "1", "--no-plot", "--no-progress", "--no-reference"]
        + ["--out", str(tmp_path), "--name", "cli"]
    )
    plan = ["--parts", "panel", "--panel", "paper_drop_11", "--panel-variants", "tuned_vdn"]
    plan += ["--episodes", "2", "--episode-length", "20", "--seeds", "2", "--no-plot"]
    out = study.main(
        [*plan, "--seed", "1000", "--from-run", str(run_dir), "--out", str(tmp_path)]
        + ["--name", "m"]
    )
    (record,) = out["runs"]
    assert record["trained_by"].endswith(str(run_dir))
    greedy = np.asarray(evaluate(run_dir)["final_reward_per_step_per_seed"])
    np.testing.assert_allclose(
        record["greedy_final_fraction_per_seed"], greedy / record["reference_per_step"]
    )
    team = np.load(run_dir / "metrics.npz")["team_reward"] / 20
    np.testing.assert_allclose(
        record["curve_fraction_mean"], (team / record["reference_per_step"]).mean(axis=0)
    )
    for bad in (["--seed", "0"], ["--seed", "1000", "--panel-variants", "tuned"]):
        with pytest.raises(SystemExit) as exit_info:  # not the run's seeds, not its config
            study.main([*plan, *bad, "--from-run", str(run_dir), "--out", str(tmp_path)])
        assert exit_info.value.code == 2 and "--from-run" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cli", "m"]  # nothing else written
