"""A sweep's fraction of the relaxed bound per configuration, from its ``sweep.csv``.

    python -m figures.sweep runs/sweeps/<name>/sweep.csv [--out sweep.png]

Every value is divided by the configuration's relaxed interference-free bound
(the paper's benchmark, = 1 on the plot). Lines: relaxed full eq. (4) at the
relaxed positions, the exact lattice optimum (where enumerable), best response,
gradient ascent, and the DQN's greedy policy (mean over seeds, bars = min..max).
One panel per drone count.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

#: Columns after "axis" in a sweep CSV are numbers ("" where a value does not exist).


def read_csv(path: Path) -> list[dict]:
    """Rows of a ``sweep.csv`` written by ``python -m train.sweep``, numbers as floats."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for k in list(row)[1:]:
            row[k] = float(row[k]) if row[k] != "" else None
    return rows


# (column, label, line style, width): the exact optimum is drawn wide and underneath,
# so that the heuristics that reach it stay visible on top of it.
SERIES = (
    ("exact_lattice", "exact lattice optimum", "-", 5.0),
    ("relaxed_full_eq4", "relaxed positions, full eq. (4)", ":", 1.5),
    ("best_response", "best response", "--", 1.5),
    ("gradient_ascent", "gradient ascent", "-.", 1.5),
)


def plot_sweep(csv_path: Path, out: Path | None = None) -> Path:
    csv_path = Path(csv_path)
    rows = read_csv(csv_path)
    uavs = sorted({int(r["num_uavs"]) for r in rows})
    fig, axes = plt.subplots(1, len(uavs), figsize=(5.5 * len(uavs), 4), squeeze=False)
    axis_name = rows[0]["axis"]
    for ax, num_uavs in zip(axes[0], uavs, strict=True):
        panel = sorted(
            (r for r in rows if int(r["num_uavs"]) == num_uavs), key=lambda r: r["value"]
        )
        x = np.array([r["value"] for r in panel])
        bound = np.array([r["relaxed_interference_free"] for r in panel])
        for key, label, style, width in SERIES:
            y = np.array([np.nan if r[key] is None else r[key] for r in panel]) / bound
            if np.isfinite(y).any():
                ax.plot(x, y, style, lw=width, marker="o", label=label, alpha=0.9)
        mean = np.array([r["dqn_greedy_mean"] for r in panel]) / bound
        low = mean - np.array([r["dqn_greedy_min"] for r in panel]) / bound
        high = np.array([r["dqn_greedy_max"] for r in panel]) / bound - mean
        episodes = int(panel[0]["dqn_episodes"])
        ax.errorbar(
            x,
            mean,
            yerr=[low, high],
            marker="s",
            capsize=3,
            color="k",
            label=f"DQN greedy ({episodes} episodes)",
        )
        ax.axhline(1.0, color="grey", lw=0.8)
        if axis_name in ("noise_w", "p_max_w"):
            ax.set_xscale("log")
        ax.set_xlabel(axis_name)
        ax.set_title(f"{num_uavs} drone{'s' if num_uavs > 1 else ''}")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fraction of the relaxed interference-free bound")
    axes[0][-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    out = Path(out) if out else csv_path.with_suffix(".png")
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("csv", type=Path)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    path = plot_sweep(args.csv, args.out)
    print(path)
    return path


if __name__ == "__main__":
    main()
