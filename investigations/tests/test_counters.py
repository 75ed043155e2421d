"""investigations/counters.py and ``investigations/cores_throughput.py --counters``: perf stat's counts,
what they give, and the line a machine without perf gets."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(BENCH))
import cores_throughput  # noqa: E402
import counters  # noqa: E402

#: ``perf stat -x , -e task-clock,cycles,instructions`` as perf 6.1 writes it.
COUNTED = """# started on Mon Dec 21 21:40:02 2026

61.58,msec,task-clock,61575973,100.00,0.983,CPUs utilized
3311741,,cycles,61575973,100.00,0.054,GHz
794478,,instructions,61575973,100.00,0.24,insn per cycle
"""


def test_parse_reads_each_event():
    counts = counters.parse(COUNTED)
    assert counts == {"task-clock": 61.58, "cycles": 3311741.0, "instructions": 794478.0}


def test_parse_refuses_an_event_not_counted_or_missing():
    unsupported = COUNTED.replace("3311741,,cycles", "<not supported>,,cycles")
    with pytest.raises(ValueError, match="cycles was <not supported>"):
        counters.parse(unsupported)
    with pytest.raises(ValueError, match="no count of instructions"):
        counters.parse("\n".join(COUNTED.splitlines()[:-1]))


def test_derived_statistics():
    counts = {"task-clock": 30_000.0, "cycles": 1.05e11, "instructions": 2.1e11}
    stats = counters.derived(counts, wall_s=20.0, steal_s=0.25)
    assert tuple(stats) == counters.FIELDS
    assert stats["steal_s"] == 0.25
    assert stats["cpu_s"] == pytest.approx(30.0)
    assert stats["cores_used"] == pytest.approx(1.5)
    assert stats["clock_ghz"] == pytest.approx(3.5)
    assert stats["ipc"] == pytest.approx(2.0)


def test_counter_ratios_pair_each_round_with_its_reference():
    def run(clock, ipc):
        return {
            "clock_ghz": clock,
            "ipc": ipc,
            "cores_used": 1.9,
            "steal_s": 0.5,
            "cpu_s": 60.0,
            "instructions": 4e11,
        }

    pairs = [(run(3.6, 2.0), run(3.42, 1.9)), (run(3.5, 2.0), run(3.5, 2.0))]
    ratios = cores_throughput._counter_ratios(pairs)
    assert ratios["clock_ratio_per_round"] == pytest.approx([0.95, 1.0])
    assert ratios["clock_ratio_median"] == pytest.approx(0.975)
    assert ratios["ipc_ratio_median"] == pytest.approx(0.975)
    assert ratios["clock_ghz_median"] == pytest.approx(3.46)
    assert [run["clock_ghz"] for run in ratios["counters_every_run"]] == [3.42, 3.5]


def test_steal_seconds_reads_the_eighth_count():
    tick = os.sysconf("SC_CLK_TCK")
    stat = f"cpu  4714062 0 395622 2218412 5243 0 1714 {5 * tick} 0 0\ncpu0 1 2 3 4 5 6 7 8\n"
    assert counters.steal_seconds(stat) == pytest.approx(5.0)
    assert counters.steal_seconds("cpu  1 2 3 4\n") == 0.0  # a kernel without steal time
    assert counters.steal_seconds() >= 0.0


def test_counters_without_perf_is_one_line_and_exit_2(tmp_path):
    # A PATH with this interpreter and nothing else: no perf.
    (tmp_path / "python").symlink_to(sys.executable)
    proc = subprocess.run(
        [str(tmp_path / "python"), str(BENCH / "cores_throughput.py"), "--counters"],
        capture_output=True,
        text=True,
        env={"PATH": str(tmp_path), "PYTHONPATH": str(BENCH.parent)},
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --counters: perf is not on PATH (Debian's package linux-perf)"
    ]


def test_rows_give_counter_ratios_only_where_both_runs_were_counted():
    def timed(wall, clock=None):
        run = {"wall_s": wall, "chunk_end_s": []}
        if clock is not None:
            run.update(cpu_s=wall, cores_used=1.0, clock_ghz=clock, ipc=2.0)
            run.update(instructions=1e11, steal_s=0.0)
        return run

    root = cores_throughput.ROOT
    settings = [
        ("seeds1_one_thread", 1, {"PJRT_NPROC": "1"}, [], root),
        ("seeds2_default", 2, {}, [], root),
        ("seeds2_independent", 2, None, [], root),  # timed_together counts nothing
    ]
    runs = {
        "seeds1_one_thread": [timed(30.0, 3.6), timed(32.0, 3.5)],
        "seeds2_default": [timed(33.0, 3.42), timed(35.0, 3.5)],
        "seeds2_independent": [timed(36.0), timed(37.0)],
    }
    rows = {row["setting"]: row for row in cores_throughput._rows(settings, runs, 2000, 2)}
    assert rows["seeds2_default"]["clock_ratio_per_round"] == pytest.approx([0.95, 1.0])
    assert rows["seeds2_default"]["ratio_per_round"] == pytest.approx([60 / 33, 64 / 35])
    assert "clock_ratio_per_round" not in rows["seeds2_independent"]
