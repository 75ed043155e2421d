"""The headline of a run: its 50-episode average against the optima, and when it got there.

    python -m figures.headline results/paper > results/paper/headline.json

From the run's metrics files and ``benchmarks.json`` only. Per seed: the final 50-episode average
of the team reward as a fraction of the relaxed and the exact optimum (the paper's
measure), the best such average, and the first episode at which it reaches 50, 60, 90
and 95 % of the relaxed optimum (``null``: never).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from train.run import io, metrics_log
from train.run.errors import fail

THRESHOLDS = (0.5, 0.6, 0.9, 0.95)


def trailing_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` episodes, at each episode from ``window`` on.

    ``x [S, E]`` gives ``[S, E - window + 1]``; entry ``j`` ends at episode ``j + window``.
    """
    c = np.cumsum(np.pad(x.astype(np.float64), [(0, 0), (1, 0)]), axis=1)
    return (c[:, window:] - c[:, :-window]) / window


def headline(run_dir: Path, window: int = 50) -> dict:
    run_dir = Path(run_dir)
    manifest = io.load_manifest(run_dir)
    length = manifest["config"]["env"]["episode_length"]
    bench = io.load_json(run_dir / "benchmarks.json")
    team = metrics_log.read(run_dir)["team_reward"]  # [S, E]
    average = trailing_mean(team, window) / length  # per step
    relaxed = bench["relaxed_interference_free_per_step"]
    exact = bench.get("exact_lattice_per_step")
    out = {
        "run_dir": str(run_dir),
        "episodes": int(team.shape[1]),
        "window_episodes": window,
        "relaxed_per_step": relaxed,
        "exact_per_step": exact,
        "final_average_per_step": average[:, -1].tolist(),
        "final_fraction_of_relaxed": (average[:, -1] / relaxed).tolist(),
        "best_fraction_of_relaxed": (average.max(axis=1) / relaxed).tolist(),
    }
    if exact is not None:
        out["final_fraction_of_exact"] = (average[:, -1] / exact).tolist()
    for threshold in THRESHOLDS:
        reached = average / relaxed >= threshold
        first = [int(np.argmax(r)) + window if r.any() else None for r in reached]
        out[f"first_episode_at_{round(100 * threshold)}_percent_of_relaxed"] = first
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--window", type=int, default=50)
    args = p.parse_args(argv)
    if args.window < 1:
        fail(f"--window {args.window} is out of range: allowed an integer >= 1 (episodes)")
    try:
        result = headline(args.run_dir, args.window)
    except ValueError as err:
        fail(str(err))
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
