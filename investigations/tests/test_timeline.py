"""investigations/timeline.py's spans, read from the events of a run's processes."""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import start_up  # noqa: E402
import timeline  # noqa: E402


def test_the_spans_name_the_worker_lag_the_gathers_and_the_tail():
    process_0 = [
        [0.0, "interpreter start"],
        [2.0, "program 1 start"],
        [3.0, "program 1 end"],
        [3.5, "program 2 start"],
        [10.0, "program 2 end"],
        [10.0, "to_host start"],
        [25.0, "to_host end"],
        [25.5, "to_host start"],
        [38.0, "to_host end"],
        [39.0, "exit"],
    ]
    worker = [
        [0.2, "interpreter start"],
        [2.5, "program 2 compile start"],
        [9.0, "program 2 compile end"],
        [10.5, "program 1 end"],
        [10.7, "program 2 end"],
    ]
    spans = timeline.spans({"wall_s": 39.5, "events": [process_0, worker]})
    assert spans["worker_lag_s"] == 0.7
    assert spans["gathers_s"] == [15.0, 12.5]
    assert spans["tail_s"] == 1.5
    assert spans["programs_ready_s"][1] == {"program 1 end": 10.5, "program 2 end": 10.7}
    assert spans["programs_compiled_ahead_s"] == [{}, {"program 2 compile end": 9.0}]
    alone = timeline.spans({"wall_s": 39.5, "events": [process_0]})
    assert "worker_lag_s" not in alone


class _Running:
    def poll(self):
        return None


def test_a_run_is_training_once_every_process_has_dispatched_a_chunk(tmp_path, monkeypatch):
    (tmp_path / "1.txt").write_text("100.0 interpreter start\n112.5 to_host start\n")
    (tmp_path / "2.txt").write_text("100.2 interpreter start\n113.25 to_host start\n")
    assert start_up._wait_until_training(tmp_path, 2, _Running(), time.time()) == 113.25
    (tmp_path / "2.txt").write_text("100.2 interpreter start\n")  # still compiling
    monkeypatch.setattr(start_up, "LIMIT_S", 0.2)
    assert start_up._wait_until_training(tmp_path, 2, _Running(), time.time()) is None
