"""Throughput ratios over paired rounds of `investigations/cores_throughput.py`, pooled across its files.

    python investigations/rounds.py results/bench/cores_throughput_owner*.json [--setting seeds2_default]

Each round of the benchmark times the reference (``seeds1_one_thread``) and every other
setting minutes apart. On a shared machine the same command's wall time drifts from one
round to the next by as much as a code change moves it, so a single round says little.
This pools the rounds of several files and prints:

* ``ratio_of_totals``: every run's steps over every run's seconds, against the
  reference's, the throughput ratio over all rounds;
* ``ratio_of_totals_ci95``: a 95 % paired bootstrap interval of it (rounds drawn with
  replacement, each with its reference run), fixed seed, so the same files give the
  same interval;
* ``ratio_per_round`` with its standard deviation, beside ``reference_self_sd``: the
  standard deviation of the ratio between the reference's runs in consecutive rounds of
  a file, the same command timed against itself. Where the two are alike, the spread of single
  rounds is the machine's, not the code's.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

REFERENCE = "seeds1_one_thread"


def ratio_of_totals(reference_s, setting_s, seeds: int) -> float:
    """``seeds`` × the reference's total seconds over the setting's: the throughput ratio
    of a ``seeds``-seed setting against a one-seed reference over paired rounds."""
    if len(reference_s) != len(setting_s) or not reference_s:
        raise ValueError("one reference run per round of the setting is needed")
    return seeds * float(np.sum(reference_s)) / float(np.sum(setting_s))


def bootstrap_interval(
    reference_s, setting_s, seeds: int, level: float = 0.95, draws: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """The ``level`` percentile interval of :func:`ratio_of_totals` over ``draws``
    resamples of the rounds (with replacement, each round's two runs kept together)."""
    reference, setting = np.asarray(reference_s, float), np.asarray(setting_s, float)
    if reference.shape != setting.shape or reference.ndim != 1 or reference.size == 0:
        raise ValueError("one reference run per round of the setting is needed")
    rounds = np.random.default_rng(seed).integers(0, reference.size, (draws, reference.size))
    ratios = seeds * reference[rounds].sum(axis=1) / setting[rounds].sum(axis=1)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(ratios, [tail, 100 - tail])
    return float(low), float(high)


def reference_self_sd(reference_s_by_report: list[list[float]]) -> float:
    """Standard deviation of the ratio of consecutive reference runs within each report:
    how far the same command moves between rounds (runs of two reports are not paired)."""
    consecutive = [
        b / a for runs in reference_s_by_report for a, b in zip(runs[:-1], runs[1:], strict=True)
    ]
    if len(consecutive) < 2:
        raise ValueError("at least three reference runs are needed")
    return statistics.stdev(consecutive)


def report_walls(report: dict, setting: str) -> tuple[list[float], list[float], int]:
    """The reference's and ``setting``'s wall seconds, round by round, in one report,
    and the setting's seeds."""
    rows = {row["setting"]: row for row in report["results"]}
    if REFERENCE not in rows or setting not in rows:
        raise ValueError(f"a report lacks setting {REFERENCE!r} or {setting!r}")
    reference, row = rows[REFERENCE], rows[setting]
    return reference["wall_s_every_run"], row["wall_s_every_run"], row["seeds"]


def pooled(reports: list[dict], setting: str) -> dict:
    """Every statistic of the module docstring, for ``setting`` over ``reports``' rounds."""
    per_report = [report_walls(report, setting) for report in reports]
    reference = [s for ref, _, _ in per_report for s in ref]
    walls = [s for _, runs, _ in per_report for s in runs]
    seeds = per_report[-1][2]
    per_round = [seeds * r / t for r, t in zip(reference, walls, strict=True)]
    low, high = bootstrap_interval(reference, walls, seeds)
    return {
        "setting": setting,
        "rounds": len(per_round),
        "ratio_of_totals": ratio_of_totals(reference, walls, seeds),
        "ratio_of_totals_ci95": [low, high],
        "ratio_median_of_rounds": statistics.median(per_round),
        "rounds_below_1_8": sum(ratio < 1.8 for ratio in per_round),
        "ratio_per_round_sd": statistics.stdev(per_round),
        "reference_self_sd": reference_self_sd([ref for ref, _, _ in per_report]),
        "ratio_per_round": per_round,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", type=Path, nargs="+", help="cores_throughput JSON reports")
    p.add_argument("--setting", default="seeds2_default")
    args = p.parse_args(argv)
    from train.run.errors import fail

    reports = []
    for path in args.files:
        try:
            reports.append(json.loads(path.read_text()))
        except (OSError, ValueError) as err:
            fail(f"{path}: not a readable cores_throughput report ({err})")
    try:
        report = {"files": [str(path) for path in args.files], **pooled(reports, args.setting)}
    except (KeyError, TypeError, ValueError) as err:
        fail(f"--setting {args.setting}: {err}")
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
