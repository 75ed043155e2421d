"""investigations/rounds.py: the pooled throughput ratio of paired rounds, and its interval;
investigations/cores_throughput.py: the order of each round."""

import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(BENCH))
import cores_throughput  # noqa: E402
import rounds  # noqa: E402


def report(reference_s, setting_s, seeds=2):
    rows = [
        {"setting": "seeds1_one_thread", "seeds": 1, "wall_s_every_run": reference_s},
        {"setting": f"seeds{seeds}_default", "seeds": seeds, "wall_s_every_run": setting_s},
    ]
    return {"results": rows}


def test_ratio_of_totals_is_throughput_over_all_rounds():
    # The rounds' ratios are 1.5 and 2.0 (mean 1.75); all steps over all seconds: 1.8.
    assert rounds.ratio_of_totals([30.0, 60.0], [40.0, 60.0], 2) == pytest.approx(1.8)
    with pytest.raises(ValueError):
        rounds.ratio_of_totals([40.0], [50.0, 50.0], 2)


def test_interval_is_a_point_where_every_round_has_the_same_ratio():
    # Every round 1.8x, at very different speeds: every resample gives 1.8.
    reference = [30.0, 45.0, 60.0, 35.0]
    setting = [2 * r / 1.8 for r in reference]
    low, high = rounds.bootstrap_interval(reference, setting, 2)
    assert low == pytest.approx(1.8) and high == pytest.approx(1.8)


def test_interval_holds_the_ratio_narrows_with_rounds_and_repeats_with_its_seed():
    reference = [40.0, 52.0, 38.0, 45.0, 41.0, 49.0]
    setting = [41.0, 60.0, 44.0, 47.0, 46.0, 52.0]
    ratio = rounds.ratio_of_totals(reference, setting, 2)
    low, high = rounds.bootstrap_interval(reference, setting, 2)
    assert low < ratio < high
    wide = high - low
    low4, high4 = rounds.bootstrap_interval(reference * 4, setting * 4, 2)
    assert high4 - low4 < 0.7 * wide  # four times the rounds: about half the width
    assert rounds.bootstrap_interval(reference, setting, 2) == (low, high)
    assert rounds.bootstrap_interval(reference, setting, 2, seed=1) != (low, high)


def test_pooled_rounds_over_files(tmp_path):
    first = report([40.0, 50.0, 45.0], [42.0, 58.0, 47.0])
    second = report([44.0, 39.0], [50.0, 41.0])
    stats = rounds.pooled([first, second], "seeds2_default")
    assert stats["rounds"] == 5
    assert stats["ratio_of_totals"] == pytest.approx(2 * 218.0 / 238.0)
    assert stats["ratio_per_round"][3] == pytest.approx(2 * 44.0 / 50.0)
    assert stats["rounds_below_1_8"] == sum(r < 1.8 for r in stats["ratio_per_round"])
    consecutive = [50 / 40, 45 / 50, 39 / 44]  # not 44 / 45: two files' runs
    assert stats["reference_self_sd"] == pytest.approx(statistics.stdev(consecutive))


def test_command_line_pools_files_and_rejects_a_missing_setting(tmp_path):
    path = tmp_path / "a.json"
    path.write_text(json.dumps(report([40.0, 50.0, 45.0], [42.0, 58.0, 47.0])))
    ok = subprocess.run(
        [sys.executable, str(BENCH / "rounds.py"), str(path)], capture_output=True, text=True
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["rounds"] == 3
    bad = subprocess.run(
        [sys.executable, str(BENCH / "rounds.py"), str(path), "--setting", "seeds8_default"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "--setting seeds8_default" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_rounds_alternate_the_order_of_the_settings():
    settings = [("a",), ("b",), ("c",)]
    assert cores_throughput.round_order(settings, 0) == settings
    assert cores_throughput.round_order(settings, 1) == settings[::-1]
    assert cores_throughput.round_order(settings, 2) == settings
