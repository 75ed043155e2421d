"""The study's figure, from its ``study.json`` (``python -m train.study``).

    python -m figures.study runs/study/study.json [--out study.png] [--table]

``--table`` also prints the study as Markdown tables (the ones in docs/study.md).

Panels: (a) learning curves of the variants on the paper's 2 × 2 × 2 physics,
team reward per step as a fraction of the exact optimum (mean over seeds, band
min..max, 10-episode moving average); (b) the greedy policy's settled fraction per
seed and variant, with wall time; (c) the harder configurations, mean and worst
seed of the greedy fraction of the best known value; (d) the compressed paper
schedule with three replay-memory sizes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _smooth(x, window: int = 10) -> np.ndarray:
    x = np.asarray(x, float)
    window = max(1, min(window, len(x)))
    cumulative = np.cumsum(np.insert(x, 0, 0.0))
    head = cumulative[1:window] / np.arange(1, window)
    return np.concatenate([head, (cumulative[window:] - cumulative[:-window]) / window])


def _color(i: int):
    # tab20's dark shades first: eleven variants need more than the default ten colours.
    return plt.get_cmap("tab20")((2 * i) % 20 + (2 * i) // 20)


def _curves(ax, runs, title):
    for i, run in enumerate(runs):
        mean = _smooth(run["curve_fraction_mean"])
        episodes = np.arange(1, len(mean) + 1)
        (line,) = ax.plot(episodes, mean, lw=1.4, label=run["variant"], color=_color(i))
        ax.fill_between(
            episodes,
            _smooth(run["curve_fraction_min"]),
            _smooth(run["curve_fraction_max"]),
            color=line.get_color(),
            alpha=0.12,
        )
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("team reward per step / best known value")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")


def _fraction_axes(ax, ylabel: str, title: str, legend_loc: str) -> None:
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, loc=legend_loc)
    ax.grid(alpha=0.3)


def plot_study(json_path: Path, out: Path | None = None) -> Path:
    json_path = Path(json_path)
    runs = json.loads(json_path.read_text())["runs"]
    variants = [r for r in runs if r["part"] == "variants"]
    harder = [r for r in runs if r["part"] == "harder"]
    collapse = [r for r in runs if r["part"] == "collapse"]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9))
    (a, b), (c, d) = axes
    if variants:
        _curves(a, variants, "(a) 2 drones × 2 users × 2 pilots: learning curves")
        for i, run in enumerate(variants):
            greedy = np.asarray(run["greedy_final_fraction_per_seed"])
            jitter = np.linspace(-0.15, 0.15, len(greedy))
            b.scatter(np.full(len(greedy), i) + jitter, greedy, s=18, color=_color(i))
            b.text(i, 0.02, f"{run['wall_s']:.0f} s", ha="center", fontsize=6)
        labels = [r["variant"] for r in variants]
        b.set_xticks(range(len(variants)), labels, rotation=35, ha="right", fontsize=7)
        b.axhline(0.97, color="k", ls="--", lw=0.8, label="97 %")
        _fraction_axes(
            b,
            "greedy settled value / exact optimum, per seed",
            "(b) greedy policy per seed (label: wall time, all seeds)",
            "lower right",
        )
    if harder:
        names = sorted(
            {r["configuration"] for r in harder}, key=[r["configuration"] for r in harder].index
        )
        kinds = sorted({r["variant"] for r in harder}, key=[r["variant"] for r in harder].index)
        width = 0.8 / len(kinds)
        for k, variant in enumerate(kinds):
            rows = {r["configuration"]: r for r in harder if r["variant"] == variant}
            greedy = [np.asarray(rows[n]["greedy_final_fraction_per_seed"]) for n in names]
            x = np.arange(len(names)) + (k - (len(kinds) - 1) / 2) * width
            c.bar(x, [g.mean() for g in greedy], width, label=f"{variant}: mean", alpha=0.7)
            c.scatter(x, [g.min() for g in greedy], marker="v", color="k", s=20, zorder=3)
        c.scatter([], [], marker="v", color="k", label="worst seed")
        c.set_xticks(range(len(names)), names, rotation=20)
        c.axhline(0.95, color="k", ls="--", lw=0.8)
        _fraction_axes(
            c, "greedy settled value / best known value", "(c) harder configurations", "lower left"
        )
    if collapse:
        _curves(d, collapse, "(d) compressed paper schedule: replay memory size")
    for ax in (a, b, c, d):
        if not ax.has_data():
            ax.set_visible(False)
    fig.tight_layout()
    out = Path(out) if out else json_path.with_suffix(".png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def markdown_tables(json_path: Path) -> str:
    """Per run: best known value, greedy mean / worst seed / seeds >= 97 %, final mean, wall."""
    runs = json.loads(Path(json_path).read_text())["runs"]
    lines = []
    for part in ("variants", "harder", "collapse"):
        rows = [r for r in runs if r["part"] == part]
        if not rows:
            continue
        lines += [
            f"**{part}**",
            "",
            "| configuration | variant | episodes | greedy mean | worst seed | seeds ≥ 97 % "
            "| last-50 mean (ε-greedy) | wall, all seeds |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            greedy = np.asarray(r["greedy_final_fraction_per_seed"])
            curve = np.asarray(r["curve_fraction_mean"])
            lines.append(
                f"| {r['configuration']} | {r['variant']} | {len(curve)} "
                f"| {100 * greedy.mean():.1f} % | {100 * greedy.min():.1f} % "
                f"| {int((greedy >= 0.97).sum())}/{len(greedy)} "
                f"| {100 * curve[-50:].mean():.1f} % | {r['wall_s']:.0f} s |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study_json", type=Path)
    p.add_argument("--out", type=Path)
    p.add_argument("--table", action="store_true", help="print Markdown tables too")
    args = p.parse_args(argv)
    out = plot_study(args.study_json, args.out)
    print(out)
    if args.table:
        print(markdown_tables(args.study_json))
    return out


if __name__ == "__main__":
    main()
