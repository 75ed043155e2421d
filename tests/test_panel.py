"""``python -m figures.panel``: the held-out panel's table and figure from study files."""

import json

import pytest

pytest.importorskip("matplotlib")

from figures import panel  # noqa: E402


def _run(configuration, variant, settled, drop=11):
    return {
        "part": "panel",
        "configuration": configuration,
        "variant": variant,
        "users_seed": drop,
        "greedy_final_fraction_per_seed": settled,
        "greedy_episode_fraction_of_relaxed_per_seed": [0.5 * s for s in settled],
        "final_50_mean_fraction_of_relaxed_per_seed": [0.4 * s for s in settled],
    }


def test_the_table_and_figure_of_two_study_files(tmp_path, capsys):
    tuned = {"runs": [_run("paper_drop_11", "tuned", [1.0, 0.5]), {"part": "harder"}]}
    vdn = {"runs": [_run("paper_drop_11", "tuned_vdn", [0.98, 0.97])]}
    paths = [tmp_path / "a.json", tmp_path / "b.json"]
    for path, study in zip(paths, (tuned, vdn), strict=True):
        path.write_text(json.dumps(study))
    out = panel.main([*map(str, paths), "--out", str(tmp_path / "p.png"), "--table"])
    assert out.stat().st_size > 0
    table = capsys.readouterr().out
    assert "| paper_drop_11 | 11 | tuned | 75.0 % | 50.0 % | 1/2 | 37.5 %, 25.0 % |" in table
    assert "| paper_drop_11 | 11 | tuned_vdn | 97.5 % | 97.0 % | 2/2 |" in table


def test_a_study_without_panel_runs_is_refused(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"runs": [{"part": "variants"}]}))
    with pytest.raises(SystemExit) as exit_info:
        panel.main([str(path)])
    assert exit_info.value.code == 2 and "no panel" in capsys.readouterr().err


def test_an_ablation_of_one_configuration_draws_a_bar_per_variant(tmp_path):
    runs = [_run("paper_drop_11", name, [0.9, 0.8]) for name in ("tuned", "without_features")]
    path = tmp_path / "ablation.json"
    path.write_text(json.dumps({"runs": [{**r, "part": "ablation"} for r in runs]}))
    out = panel.main([str(path), "--out", str(tmp_path / "a.png")])
    assert out.stat().st_size > 0
