"""Which drones never leave their start point: the share of training episodes each ended on it.

    python -m figures.parked runs/<run> [runs/<run2> ...] --window 100 [--out parked.png]

Reads each run's ``metrics.npz`` (``final_uav_xy_m [seeds, episodes, A, 2]``: where every
drone was at the end of every training episode) and its configuration's start points
(``EnvParams.uav_start_xy_m``; a run with ``exploring_starts`` or ``start="random"`` has
no fixed start and is refused). Prints a Markdown table, one row per run and drone: the
share of episodes, over all seeds, in which the drone ended where it started, per window
of ``--window`` episodes. A drone of a team learner that learns to stay put while another
serves every user (a "lazy agent", Sunehag et al. 2018) shows as a share that grows with
training; ``--out`` draws the same shares as lines.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from train.run import driver, io
from train.run.errors import fail, file_errors_as_one_line

#: A drone within this distance of its start point counts as on it (the lattice step is
#: tens of metres, so this is "did not move" up to float32 rounding).
ON_START_M = 1.0


def parked_share(final_xy_m: np.ndarray, start_xy_m: np.ndarray, window: int) -> np.ndarray:
    """``[A, episodes // window]``: the share of episodes (all seeds) each drone ended on its start.

    Args:
      final_xy_m: ``[seeds, episodes, A, 2]`` drone positions at each episode's end, m.
      start_xy_m: ``[A, 2]`` the drones' start points, m.
      window: episodes per column; a last partial window is dropped.
    """
    seeds, episodes, agents, _ = final_xy_m.shape
    assert start_xy_m.shape == (agents, 2), (start_xy_m.shape, agents)
    if not 1 <= window <= episodes:
        raise ValueError(f"window={window} is out of range: allowed an integer in [1, {episodes}]")
    on_start = np.linalg.norm(final_xy_m - start_xy_m, axis=-1) < ON_START_M  # [S, E, A]
    columns = episodes // window
    blocks = on_start[:, : columns * window].reshape(seeds, columns, window, agents)
    return blocks.mean(axis=(0, 2)).T


def run_share(run_dir: Path, window: int) -> np.ndarray:
    """:func:`parked_share` of one run directory."""
    from train.algos.dqn import make_env

    config, _ = driver.load_run(run_dir)
    if config.exploring_starts or config.env.start != "corners":
        raise io.RunFileError(f"{run_dir}: its drones start at random points, not fixed ones")
    metrics = io.load_npz(Path(run_dir) / "metrics.npz")
    if "final_uav_xy_m" not in metrics:
        raise io.RunFileError(f"{run_dir}/metrics.npz: no 'final_uav_xy_m'")
    _, env_params = make_env(config)
    return parked_share(metrics["final_uav_xy_m"], np.asarray(env_params.uav_start_xy_m), window)


def markdown_table(runs: list[Path], shares: list[np.ndarray], window: int) -> str:
    columns = min(share.shape[1] for share in shares)
    head = " | ".join(f"{k * window + 1}–{(k + 1) * window}" for k in range(columns))
    lines = [f"| run | drone | {head} |", "|---|---|" + "---|" * columns]
    for run, share in zip(runs, shares, strict=True):
        for drone, row in enumerate(share):
            cells = " | ".join(f"{100 * x:.0f} %" for x in row[:columns])
            lines.append(f"| {Path(run).name} | {drone} | {cells} |")
    return "\n".join(lines) + "\n"


def plot(runs: list[Path], shares: list[np.ndarray], window: int, out: Path) -> Path:
    import matplotlib

    matplotlib.use("agg")
    import matplotlib.pyplot as plt

    from figures.panel import save_png

    fig, ax = plt.subplots(figsize=(7, 4))
    for run, share in zip(runs, shares, strict=True):
        episodes = (np.arange(share.shape[1]) + 0.5) * window
        for drone, row in enumerate(share):
            ax.plot(episodes, 100 * row, marker="o", label=f"{Path(run).name}, drone {drone}")
    ax.set_xlabel("training episode")
    ax.set_ylabel("episodes ending on the start point (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    return save_png(fig, out)


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--window", type=int, default=100, help="episodes per column (>= 1)")
    p.add_argument("--out", type=Path, help="also draw the shares as lines (PNG)")
    args = p.parse_args(argv)
    if args.window < 1:
        fail(f"window={args.window} is out of range: allowed an integer >= 1")
    try:
        with file_errors_as_one_line():
            shares = [run_share(run, args.window) for run in args.runs]
    except ValueError as err:  # RunFileError names the file; a window past a run's length
        fail(str(err))
    table = markdown_table(args.runs, shares, args.window)
    print(table, end="")
    if args.out:
        plot(args.runs, shares, args.window, args.out)
    return table


if __name__ == "__main__":
    main()
