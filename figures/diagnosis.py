"""The diagnosis of a saved run drawn: Q against the realised return, and the target period.

    python -m train.diagnose runs/<run> --out diagnose.json
    python -m figures.diagnosis diagnose.json [--out diagnose.png]

Left: every seed's ``Q(s_t, a_t)`` against its realised discounted return ``G_t`` along
greedy play (dots) and ε-play (crosses), one colour per seed, with the line ``Q = G``
that a converged Q lies on. Right: the team reward's mean profile over the target-copy
period (fraction of the relaxed optimum, one line per seed), when the period is a whole
number of episodes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from train.run import io  # noqa: E402
from train.run.errors import fail, file_errors_as_one_line  # noqa: E402


def plot_diagnosis(diagnosis: dict, out: Path) -> Path:
    """Draw ``diagnosis`` (:func:`train.diagnose.diagnose`'s JSON) into ``out``."""
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    colours = plt.cm.tab10.colors
    span = [np.inf, -np.inf]
    for seed in diagnosis["seeds"]:
        colour = colours[seed["seed"] % len(colours)]
        for agent in seed["agents"]:
            for play, marker in (("greedy", "."), ("epsilon", "x")):
                g, q = agent[play]["scatter_return"], agent[play]["scatter_q"]
                left.scatter(g, q, s=6, marker=marker, color=colour, alpha=0.5)
                span = [min(span[0], *g, *q), max(span[1], *g, *q)]
    left.plot(span, span, "k--", lw=1, label="Q = G")
    left.set_xlabel("realised discounted return G")
    left.set_ylabel("Q(s, a) of the action taken")
    left.set_title("greedy (.) and ε-play (x), colour = seed")
    left.legend(loc="upper left")
    period = diagnosis.get("target_period")
    if period:
        for i, profile in enumerate(period["profile_fraction_of_relaxed_per_seed"]):
            right.plot(100 * np.asarray(profile), color=colours[i % len(colours)], lw=1)
        right.set_xlabel("episode since the last target copy")
        right.set_ylabel("team reward, % of the relaxed optimum")
        right.set_title(
            f"target period {period['period_episodes']} episodes, "
            f"from episode {period['from_episode']}"
        )
    else:
        right.text(0.5, 0.5, "period not a whole number (>= 2) of episodes", ha="center")
        right.set_axis_off()
    fig.tight_layout()
    io.atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)
    return out


def main(argv=None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("diagnosis", type=Path, help="the JSON of python -m train.diagnose")
    p.add_argument("--out", type=Path, help="the figure (default: beside the JSON, .png)")
    args = p.parse_args(argv)
    out = args.out or args.diagnosis.with_suffix(".png")
    if not out.parent.is_dir():
        fail(f"--out {out}: allowed a file in an existing directory")
    with file_errors_as_one_line():
        diagnosis = io.load_json(args.diagnosis)
    if not isinstance(diagnosis, dict) or "seeds" not in diagnosis:
        fail(f"{args.diagnosis}: allowed the JSON of python -m train.diagnose (no 'seeds')")
    with file_errors_as_one_line():
        path = plot_diagnosis(diagnosis, out)
    print(path, file=sys.stderr)
    return path


if __name__ == "__main__":
    main()
