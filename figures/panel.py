"""The held-out panel: every learner on configurations and user drops it was never tuned on.

    python -m figures.panel results/panel-tuned/study.json [more study.json ...] \\
        --out results/panel.png --table

Reads the ``panel`` (and ``ablation``) runs of one or more ``train.study`` JSON files. The
figure shows, per configuration, every variant's greedy settled value per seed as a
fraction of the best known value (exact optimum, else best response), with the 97 %
line. ``--table`` prints the three measures per run in Markdown: the settled value
(mean, worst seed, seeds ≥ 97 %), the greedy episode's mean against the paper's relaxed
bound, and the last 50 training episodes' mean against it (the paper's measure).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train.run import io  # noqa: E402
from train.run.errors import fail, file_errors_as_one_line  # noqa: E402

PARTS = ("panel", "ablation")


def load_runs(paths) -> list[dict]:
    """The panel and ablation runs of every study file, in file and plan order."""
    runs = []
    for path in paths:
        study = io.load_json(Path(path))
        runs += [r for r in study.get("runs", []) if r.get("part") in PARTS]
    if not runs:
        raise io.RunFileError(f"{', '.join(map(str, paths))}: no panel or ablation runs")
    return runs


def _pct(x) -> str:
    return f"{100 * float(x):.1f} %"


def markdown_table(runs: list[dict]) -> str:
    """One row per run: its drop, the settled value and the two relaxed-bound measures."""
    lines = [
        "| configuration | drop | variant | settled: mean | worst seed | seeds ≥ 97 % "
        "| greedy episode / relaxed: mean, worst | last 50 episodes / relaxed: mean, worst |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        settled = np.asarray(r["greedy_final_fraction_per_seed"])
        episode = np.asarray(r["greedy_episode_fraction_of_relaxed_per_seed"])
        last = np.asarray(r["final_50_mean_fraction_of_relaxed_per_seed"])
        lines.append(
            f"| {r['configuration']} | {r['users_seed']} | {r['variant']} "
            f"| {_pct(settled.mean())} | {_pct(settled.min())} "
            f"| {int((settled >= 0.97).sum())}/{len(settled)} "
            f"| {_pct(episode.mean())}, {_pct(episode.min())} "
            f"| {_pct(last.mean())}, {_pct(last.min())} |"
        )
    return "\n".join(lines) + "\n"


def plot_panel(runs: list[dict], out: Path) -> Path:
    names = list(dict.fromkeys(r["configuration"] for r in runs))
    if len(names) == 1:  # one configuration (an ablation): one bar per variant
        return _plot_variants(runs, names[0], out)
    variants = list(dict.fromkeys(r["variant"] for r in runs))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(names) + 2), 4.5))
    width = 0.8 / len(variants)
    for k, variant in enumerate(variants):
        rows = {r["configuration"]: r for r in runs if r["variant"] == variant}
        x = [i + (k - (len(variants) - 1) / 2) * width for i, n in enumerate(names) if n in rows]
        settled = [
            np.asarray(rows[n]["greedy_final_fraction_per_seed"]) for n in names if n in rows
        ]
        ax.bar(x, [s.mean() for s in settled], width, alpha=0.6, label=f"{variant}: mean")
        for xi, s in zip(x, settled, strict=True):
            ax.scatter(np.full(len(s), xi), s, s=10, color="k", zorder=3)
    ax.scatter([], [], s=10, color="k", label="one seed")
    ax.axhline(0.97, color="k", ls="--", lw=0.8, label="97 %")
    ax.set_xticks(range(len(names)), names, rotation=25, ha="right", fontsize=8)
    ax.set(ylim=(0, 1.05), ylabel="greedy settled value / best known value")
    ax.set_title(
        f"held-out seeds and drops: {len(runs[0]['greedy_final_fraction_per_seed'])} seeds each"
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=len(variants) + 2, fontsize=8)
    fig.tight_layout()
    return save_png(fig, out)


def _plot_variants(runs: list[dict], configuration: str, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(runs) + 2), 4.5))
    for i, r in enumerate(runs):
        settled = np.asarray(r["greedy_final_fraction_per_seed"])
        ax.bar(i, settled.mean(), 0.7, alpha=0.6, color="C0")
        ax.scatter(np.full(len(settled), i), settled, s=10, color="k", zorder=3)
    ax.axhline(0.97, color="k", ls="--", lw=0.8, label="97 %")
    ax.set_xticks(range(len(runs)), [r["variant"] for r in runs], rotation=25, ha="right")
    ax.set(ylim=(0, 1.05), ylabel="greedy settled value / best known value")
    ax.set_title(
        f"{configuration} (drop {runs[0]['users_seed']}), held-out seeds: bar the mean, "
        "dots the seeds",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_png(fig, out)


def save_png(fig, out: Path) -> Path:
    """Write ``fig`` to ``out`` as a PNG, atomically, and close it."""
    import io as stdio

    buffer = stdio.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    io.atomic_write_bytes(out, buffer.getvalue())
    plt.close(fig)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study_json", type=Path, nargs="+")
    p.add_argument("--out", type=Path, help="the figure (default: beside the first file)")
    p.add_argument("--table", action="store_true", help="print the Markdown table too")
    args = p.parse_args(argv)
    try:
        runs = load_runs(args.study_json)
    except ValueError as err:
        fail(str(err))
    out = args.out or args.study_json[0].with_name("panel.png")
    with file_errors_as_one_line():
        plot_panel(runs, out)
    print(out)
    if args.table:
        print(markdown_table(runs))
    return out


if __name__ == "__main__":
    main()
