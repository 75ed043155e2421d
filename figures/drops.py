"""One policy on many user drops: the fraction of each drop's optimum, and three placements.

    python -m train.evaluate runs/<run> --drops 32 --drops-seed 2026 --out heldout.json
    python -m figures.drops heldout.json --out drops.png --table

Reads the JSON of ``train.evaluate --drops``. Left: every seed's settled greedy value on
every drop as a fraction of that drop's reference (exact optimum, else best response),
sorted, one line per seed, with the 95 % line. Right: three drops (the worst, the median
and the best of seed ``--seed``): the users, where the policy's drones settled and where
the reference puts them. ``--table`` prints the per-seed measures in Markdown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from figures.panel import save_png  # noqa: E402
from train.run import io  # noqa: E402
from train.run.errors import fail, file_errors_as_one_line  # noqa: E402

KEYS = ("greedy_final_fraction_per_drop", "user_xy_m_per_drop", "greedy_final_uav_xy_m_per_drop")


def load(path: Path) -> dict:
    """A ``train.evaluate --drops`` result; names the file and the missing field."""
    result = io.load_json(Path(path))
    for key in KEYS:
        if key not in result:
            raise io.RunFileError(f"{path}: no {key!r} (not a `train.evaluate --drops` result)")
    return result


def markdown_table(result: dict) -> str:
    """One row per seed: mean and worst fraction over the drops, drops ≥ 95 % and ≥ 98 %."""
    fraction = np.asarray(result["greedy_final_fraction_per_drop"])
    lines = [
        "| seed | mean | worst drop | drops ≥ 95 % | drops ≥ 98 % |",
        "|---|---|---|---|---|",
    ]
    for seed, row in enumerate(fraction):
        lines.append(
            f"| {seed} | {100 * row.mean():.1f} % | {100 * row.min():.1f} % "
            f"| {int((row >= 0.95).sum())}/{len(row)} | {int((row >= 0.98).sum())}/{len(row)} |"
        )
    lines.append(
        f"| all | {100 * fraction.mean():.1f} % | {100 * fraction.min():.1f} % "
        f"| {int((fraction >= 0.95).sum())}/{fraction.size} "
        f"| {int((fraction >= 0.98).sum())}/{fraction.size} |"
    )
    return "\n".join(lines) + "\n"


def three_drops(fraction_of_seed: np.ndarray) -> list[int]:
    """Indices of the worst, the median and the best drop of one seed."""
    order = np.argsort(fraction_of_seed, kind="stable")
    return [int(order[0]), int(order[len(order) // 2]), int(order[-1])]


def _placement(ax, result: dict, seed: int, drop: int, area_m: float) -> None:
    users = np.asarray(result["user_xy_m_per_drop"][drop])
    learned = np.asarray(result["greedy_final_uav_xy_m_per_drop"][seed][drop])
    ax.scatter(*users.T, marker="x", color="k", label="users")
    ax.scatter(*learned.T, marker="o", facecolors="none", edgecolors="C0", s=80, label="policy")
    if "reference_uav_xy_m_per_drop" in result:
        best = np.asarray(result["reference_uav_xy_m_per_drop"][drop])
        ax.scatter(*best.T, marker="s", facecolors="none", edgecolors="C3", s=40)
        ax.scatter(
            [], [], marker="s", facecolors="none", edgecolors="C3", label=result["reference"]
        )
    value = result["greedy_final_fraction_per_drop"][seed][drop]
    ax.set_title(f"drop {drop}: {100 * value:.1f} %", fontsize=9)
    ax.set(xlim=(-25, area_m + 25), ylim=(-25, area_m + 25), aspect="equal")
    ax.tick_params(labelsize=7)


def plot_drops(result: dict, out: Path, seed: int = 0) -> Path:
    area_m = float(result.get("area_m", 500.0))
    fraction = np.asarray(result["greedy_final_fraction_per_drop"])
    fig = plt.figure(figsize=(11, 4))
    grid = fig.add_gridspec(1, 4, width_ratios=[1.6, 1, 1, 1])
    ax = fig.add_subplot(grid[0])
    ranks = np.arange(1, fraction.shape[1] + 1)
    for k, row in enumerate(fraction):
        ax.plot(ranks, np.sort(row), marker=".", lw=1, label=f"seed {k}")
    ax.axhline(0.95, color="k", ls="--", lw=0.8)
    ax.set(
        xlabel="held-out drop (sorted per seed)",
        ylabel=f"settled value / {result['reference']}",
        ylim=(min(0.0, float(fraction.min())), 1.02),
    )
    ax.legend(fontsize=6, ncol=2)
    for k, drop in enumerate(three_drops(fraction[seed])):
        panel = fig.add_subplot(grid[k + 1])
        _placement(panel, result, seed, drop, area_m)
        if k == 0:
            panel.legend(fontsize=6, loc="lower left")
    fig.suptitle(
        f"{fraction.shape[0]} seeds x {fraction.shape[1]} drops from key {result['drops_seed']}"
        f" (placements: seed {seed})",
        fontsize=10,
    )
    fig.tight_layout()
    return save_png(fig, out)


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("result_json", type=Path)
    p.add_argument("--out", type=Path, help="the figure (default: beside the JSON)")
    p.add_argument("--seed", type=int, default=0, help="whose placements the panels show")
    p.add_argument("--table", action="store_true", help="print the Markdown table too")
    args = p.parse_args(argv)
    try:
        result = load(args.result_json)
    except ValueError as err:
        fail(str(err))
    seeds = len(result["greedy_final_fraction_per_drop"])
    if not 0 <= args.seed < seeds:
        fail(f"--seed {args.seed} is out of range: allowed [0, {seeds - 1}]")
    out = args.out or args.result_json.with_suffix(".png")
    with file_errors_as_one_line():
        plot_drops(result, out, args.seed)
    print(out)
    if args.table:
        print(markdown_table(result))
    return out


if __name__ == "__main__":
    main()
