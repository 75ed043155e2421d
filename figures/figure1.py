"""Figure 1 of the paper from saved runs: cumulative reward per episode, stacked by (user, pilot).

    python -m figures.figure1 runs/<run> [--out figure1.png]
    python -m figures.figure1 runs/<seed0> runs/<seed1> --out figure1.png   # runs as seeds

Dashed lines: the relaxed optimum (the paper's benchmark) and the exact lattice
optimum, per episode, from the run's ``benchmarks.json``.

Stacked areas are the seed-mean per-episode reward of every (user, pilot) pair
(seed Fig. 1's colours); the black line is the 50-episode moving average of the
team reward (mean over seeds, band = min..max over seeds).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train.run import io, metrics_log  # noqa: E402
from train.run.errors import fail, file_errors_as_one_line  # noqa: E402


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes along the last axis."""
    c = np.cumsum(np.pad(x, [(0, 0)] * (x.ndim - 1) + [(1, 0)]), axis=-1)
    n = np.arange(1, x.shape[-1] + 1)
    lo = np.maximum(n - window, 0)
    return (c[..., n] - c[..., lo]) / (n - lo)


def load_runs(run_dirs) -> dict:
    """The runs' metrics with their seeds side by side, cut to the episodes all of them hold."""
    runs = [metrics_log.read(Path(d)) for d in run_dirs]
    keys = set.intersection(*(set(m) for m in runs))
    episodes = min(m["episode_reward"].shape[1] for m in runs)
    return {k: np.concatenate([m[k][:, :episodes] for m in runs]) for k in keys}


def plot_run(run_dir, out: Path | None = None, window: int = 50, lines=None) -> Path:
    """Draw the figure of one run or of several (a list: their seeds pooled).

    ``lines`` maps a label to a horizontal reference value. The legend sits below the
    axes, so it never covers a curve.
    """
    run_dirs = [Path(d) for d in (run_dir if isinstance(run_dir, list | tuple) else [run_dir])]
    m = load_runs(run_dirs)
    team = m.get("team_reward", m["episode_reward"][..., 0])  # [S, E]
    episodes = np.arange(1, team.shape[1] + 1)
    fig, ax = plt.subplots(figsize=(8, 5.2))
    if "stream_reward" in m:
        streams = m["stream_reward"].mean(axis=0)  # [E, G, W]
        num_users, num_pilots = streams.shape[1:]
        labels = [f"user {g}, pilot {w}" for g in range(num_users) for w in range(num_pilots)]
        if len(labels) > 8:  # a legend of every stream would not fit
            labels = [None] * len(labels)
        ax.stackplot(episodes, streams.reshape(len(episodes), -1).T, labels=labels, alpha=0.8)
    avg = moving_average(team, window)
    ax.plot(episodes, avg.mean(axis=0), color="black", lw=1.5, label=f"{window}-episode average")
    if team.shape[0] > 1:
        ax.fill_between(episodes, avg.min(axis=0), avg.max(axis=0), color="black", alpha=0.15)
    # The paper draws its optimum in yellow; further reference lines get their own colours.
    colours = ["goldenrod", "crimson", "purple"]
    for (label, value), colour in zip((lines or {}).items(), colours, strict=False):
        ax.axhline(value, ls="--", lw=1.4, color=colour, label=label)
    ax.set_xlabel("episode")
    ax.set_ylabel("cumulative reward")
    names = ", ".join(d.name for d in run_dirs)
    ax.set_title(f"{names}: {team.shape[1]} episodes, {team.shape[0]} seed(s)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=8)
    fig.tight_layout()
    out = Path(out) if out else run_dirs[0] / "figure1.png"
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def benchmark_lines(run_dir: Path, steps_per_episode: int) -> dict:
    """Reference lines (per episode) from a run's ``benchmarks.json``, if it has one."""
    path = Path(run_dir) / "benchmarks.json"
    if not path.exists():
        return {}
    try:
        bench = io.load_json(path)
    except io.RunFileError as err:
        print(
            f"{err}: drawn without reference lines (train.dqn --resume rewrites it)",
            file=sys.stderr,
        )
        return {}
    lines = {"relaxed optimum (paper)": bench["relaxed_interference_free_per_step"]}
    if bench.get("exact_lattice_per_step") is not None:
        lines["exact lattice optimum"] = bench["exact_lattice_per_step"]
    elif bench.get("best_response_per_step") is not None:
        lines["best response (feasible)"] = bench["best_response_per_step"]
    return {k: v * steps_per_episode for k, v in lines.items()}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path, nargs="+", help="one run, or several drawn as seeds")
    p.add_argument("--out", type=Path)
    p.add_argument("--window", type=int, default=50)
    args = p.parse_args(argv)
    if args.window < 1:
        fail(f"--window {args.window} is out of range: allowed an integer >= 1 (episodes)")
    try:
        manifests = [io.load_manifest(d) for d in args.run_dir]
        for d in args.run_dir:
            metrics_log.read(d)
        length = manifests[0]["config"].get("env", {}).get("episode_length")
        if not isinstance(length, int) or length < 1:
            raise io.RunFileError(f"{args.run_dir[0] / 'manifest.json'} has no episode_length")
        lines = benchmark_lines(args.run_dir[0], length)
    except ValueError as err:  # RunFileError names the file
        fail(str(err))
    with file_errors_as_one_line():
        print(plot_run(args.run_dir, args.out, args.window, lines))


if __name__ == "__main__":
    main()
