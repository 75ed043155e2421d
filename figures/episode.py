"""See the policy: one greedy episode of a saved run as an animation.

    python -m figures.episode runs/<run> [--seed K] [--frames 80] [--out episode.gif]

Left, the area from above: every user (a square, in the colour of the drone that serves
it, labelled with its pilot and power level, or "off"), every drone's path so far and its
position. Right, the team reward per step so far against the run's exact and relaxed
optima (from ``benchmarks.json``). The episode is the one ``train.evaluate`` plays for
that seed, from the configuration's own start points. Writes a GIF (matplotlib's Pillow
writer; Pillow comes with matplotlib) and a PNG of the last frame beside it.

This is the one figure that plays a policy, so it is the one module of ``figures/`` that
imports the trainer (``train.evaluate``); every other figure only reads saved files.
"""

from __future__ import annotations

import argparse
import io as stdio
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from train.run import io, rundir  # noqa: E402
from train.run.errors import fail, file_errors_as_one_line  # noqa: E402

COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def stream_labels(power_w: np.ndarray, p_max_w: float, num_levels: int) -> list[str]:
    """Each user's pilots and levels at one step (``"p1 L3"``, ``"off"``); ``power_w [G, W]``."""
    labels = []
    for row in power_w:
        on = np.flatnonzero(row > 0)
        levels = np.rint(row[on] / p_max_w * num_levels).astype(int)
        labels.append(" ".join(f"p{w} L{lv}" for w, lv in zip(on, levels, strict=True)) or "off")
    return labels


def frame_steps(length: int, frames: int) -> np.ndarray:
    """The steps drawn: ``frames`` of them, evenly spread, the last step included."""
    return np.unique(np.linspace(0, length - 1, min(frames, length)).round().astype(int))


def draw(trace: dict, users_xy_m, area_m: float, p_max_w: float, levels: int, lines: dict):
    """The figure and its ``update(step)``, which draws the episode up to ``step``."""
    fig, (ax_map, ax_reward) = plt.subplots(1, 2, figsize=(10, 4.6))
    uav_xy = trace["uav_xy_m"]  # [T, A, 2]
    team = trace["team_reward"]  # [T]
    num_uavs = uav_xy.shape[1]

    def update(step: int):
        ax_map.clear()
        ax_map.set(xlim=(-10, area_m + 10), ylim=(-10, area_m + 10), aspect="equal")
        ax_map.set(xlabel="x (m)", ylabel="y (m)", title=f"step {step + 1} of {len(team)}")
        serving = trace["association"][step]
        labels = stream_labels(trace["power_w"][step], p_max_w, levels)
        for g, (x, y) in enumerate(users_xy_m):
            colour = COLOURS[serving[g] % len(COLOURS)]
            ax_map.scatter(x, y, marker="s", s=60, color=colour, zorder=2)
            ax_map.annotate(f"user {g}: {labels[g]}", (x, y), (6, 6), textcoords="offset points")
        for a in range(num_uavs):
            colour = COLOURS[a % len(COLOURS)]
            path = uav_xy[: step + 1, a]
            ax_map.plot(path[:, 0], path[:, 1], color=colour, alpha=0.5)
            # Above the users, edged in black: a drone over a user it serves (same colour)
            # stays visible.
            ax_map.scatter(
                *path[-1],
                marker="^",
                s=120,
                color=colour,
                edgecolors="black",
                linewidths=1.2,
                label=f"drone {a}",
                zorder=4,
            )
        ax_map.legend(loc="upper left", bbox_to_anchor=(0, -0.12), ncol=num_uavs, frameon=False)
        ax_reward.clear()
        ax_reward.plot(np.arange(1, step + 2), team[: step + 1], color="black")
        for (label, value), style in zip(lines.items(), ("--", ":"), strict=False):
            ax_reward.axhline(value, linestyle=style, color="grey", label=label)
        top = max([team.max(), *lines.values()]) * 1.05
        ax_reward.set(xlim=(0, len(team)), ylim=(0, top), xlabel="step")
        ax_reward.set(ylabel="team reward (bit/s/Hz)", title="team reward per step")
        if lines:
            ax_reward.legend(loc="lower right")
        fig.tight_layout()

    return fig, update


def reference_lines(run_dir: Path) -> dict:
    path = Path(run_dir) / "benchmarks.json"
    try:
        bench = io.load_json(path) if path.exists() else {}
    except io.RunFileError:
        bench = {}
    names = {
        "exact_lattice_per_step": "exact optimum",
        "relaxed_interference_free_per_step": "relaxed optimum",
    }
    return {label: bench[k] for k, label in names.items() if bench.get(k)}


def write_animation(run_dir: Path, seed: int = 0, frames: int = 80, out: Path | None = None):
    """Play seed ``seed``'s greedy episode and write ``out`` (GIF) and its last frame (PNG)."""
    from train.evaluate import greedy_episode

    run_dir = Path(run_dir)
    trace, config, params = greedy_episode(run_dir, seed)
    out = Path(out) if out is not None else run_dir / f"episode-seed{seed}.gif"
    fig, update = draw(
        trace,
        np.asarray(params.user_xy_m),
        config.env.area_m,
        float(params.p_max_w),
        config.env.num_power_levels,
        reference_lines(run_dir),
    )
    steps = frame_steps(len(trace["team_reward"]), frames)
    animation = FuncAnimation(fig, update, frames=steps)
    tmp = out.with_name(f".{out.name}.tmp.gif")
    still = out.with_suffix(".png")
    if out.parent.resolve() == run_dir.resolve():
        # Listed before they are written, so --overwrite of the run replaces them (and an
        # interrupted GIF) and nothing of the user's that only shares their names.
        rundir.record_owned(run_dir, out.name, still.name, tmp.name)
    animation.save(tmp, writer=PillowWriter(fps=10))
    tmp.replace(out)
    update(int(steps[-1]))
    buffer = stdio.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    io.atomic_write_bytes(still, buffer.getvalue())
    plt.close(fig)
    return out, still


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("--seed", type=int, default=0, help="which of the run's seeds plays")
    p.add_argument("--frames", type=int, default=80, help="frames of the GIF (evenly spread)")
    p.add_argument("--out", type=Path, help="the GIF (default RUN/episode-seed<K>.gif)")
    args = p.parse_args(argv)
    if args.frames < 1:
        fail(f"--frames {args.frames} is out of range: allowed an integer >= 1")
    if args.out is not None and args.out.exists():
        fail(f"--out {args.out} exists: allowed a path that does not (nothing is overwritten)")
    try:
        io.load_manifest(args.run_dir)
    except ValueError as err:
        fail(str(err))
    with file_errors_as_one_line():
        try:
            gif, png = write_animation(args.run_dir, args.seed, args.frames, args.out)
        except ValueError as err:
            fail(str(err))
    print(f"wrote {gif} and {png}")
    return gif, png


if __name__ == "__main__":
    main()
