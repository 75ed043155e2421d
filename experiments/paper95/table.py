"""The screen's table from the files ``screen.sh`` writes under ``results/paper95/SCALE/``.

    python experiments/paper95/table.py a   # results/paper95/screen-a.json, and Markdown
    python experiments/paper95/table.py a --docs   # also the table in docs/results.md

Scale (b) keeps one folder per seed (``results/paper95/b/NAME/sSEED/``); a row pools the
seeds that have finished.

Per candidate (the order of candidates.txt): the seeds whose final 50-episode average
reaches 90 % and 95 % of the relaxed optimum, its mean and worst seed, the seeds whose
greedy episode from the reset averages >= 95 % of relaxed (the paper's measure played
without exploration), the greedy policy's settled value as a fraction of the exact optimum
(mean, and the seeds at >= 95 %), and the diagnosis's Q over the realised return along
ε-play (median over seeds and agents).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def candidates() -> list[tuple[str, str]]:
    rows = []
    for line in (HERE / "candidates.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, flags = (part.strip() for part in line.split("|", 1))
            rows.append((name, flags))
    return rows


def row(folders: list[Path], name: str, flags: str) -> dict:
    """One candidate's row from its folders: one run of many seeds, or one run per seed."""
    final, greedy, episode, ratios, relaxed = [], [], [], [], None
    for folder in folders:
        headline = json.loads((folder / "headline.json").read_text())
        evaluate = json.loads((folder / "evaluate.json").read_text())
        diagnosis = json.loads((folder / "diagnose.json").read_text())
        final += headline["final_fraction_of_relaxed"]
        greedy += evaluate["greedy_final_fraction_of_exact_lattice"]
        relaxed = headline["relaxed_per_step"]
        episode += [v / relaxed for v in evaluate["mean_reward_per_step_per_seed"]]
        ratios += [
            agent["epsilon"]["q_over_return"]
            for seed in diagnosis["seeds"]
            for agent in seed["agents"]
            if agent["epsilon"]["q_over_return"] is not None
        ]
    final, greedy, episode = np.asarray(final), np.asarray(greedy), np.asarray(episode)
    return {
        "name": name,
        "flags": flags,
        "seeds": int(final.size),
        "seeds_at_90_percent": int(np.sum(final >= 0.90)),
        "seeds_at_95_percent": int(np.sum(final >= 0.95)),
        "mean_fraction_of_relaxed": float(final.mean()),
        "worst_fraction_of_relaxed": float(final.min()),
        "final_fraction_of_relaxed_per_seed": final.tolist(),
        "greedy_episode_fraction_of_relaxed_per_seed": episode.tolist(),
        "greedy_episode_seeds_at_95_percent_of_relaxed": int(np.sum(episode >= 0.95)),
        "greedy_fraction_of_exact_mean": float(greedy.mean()),
        "greedy_seeds_at_95_percent_of_exact": int(np.sum(greedy >= 0.95)),
        "greedy_fraction_of_exact_per_seed": greedy.tolist(),
        "epsilon_play_q_over_return_median": float(np.median(ratios)) if ratios else None,
        "relaxed_per_step": relaxed,
    }


def markdown(rows: list[dict]) -> str:
    lines = [
        "| candidate | flags | ≥ 90 % | ≥ 95 % | mean | worst | greedy episode ≥ 95 % "
        "| greedy settled, % of exact (≥ 95 %) | Q / return |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        n = r["seeds"]
        ratio = r["epsilon_play_q_over_return_median"]
        lines.append(
            f"| {r['name']} | `{r['flags'] or '(preset)'}` | {r['seeds_at_90_percent']}/{n} "
            f"| {r['seeds_at_95_percent']}/{n} | {100 * r['mean_fraction_of_relaxed']:.1f} % "
            f"| {100 * r['worst_fraction_of_relaxed']:.1f} % "
            f"| {r['greedy_episode_seeds_at_95_percent_of_relaxed']}/{n} "
            f"| {100 * r['greedy_fraction_of_exact_mean']:.1f} % "
            f"({r['greedy_seeds_at_95_percent_of_exact']}/{n}) "
            f"| {'—' if ratio is None else f'{ratio:.2f}'} |"
        )
    return "\n".join(lines)


def write_into_docs(scale: str, table: str) -> None:
    """Replace the table between docs/results.md's markers of this scale."""
    docs = ROOT / "docs" / "results.md"
    start, end = f"<!-- paper95 screen-{scale} -->", f"<!-- /paper95 screen-{scale} -->"
    text = docs.read_text()
    before, rest = text.split(start, 1)
    _, after = rest.split(end, 1)
    docs.write_text(f"{before}{start}\n{table}\n{end}{after}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    docs = "--docs" in argv
    argv = [a for a in argv if a != "--docs"]
    if len(argv) != 1 or argv[0] not in ("a", "b"):
        print("error: SCALE: allowed a or b (and --docs)", file=sys.stderr)
        return 2
    scale = argv[0]
    base = ROOT / "results" / "paper95" / scale
    rows = []
    for name, flags in candidates():
        folder = base / name
        folders = sorted(f for f in folder.glob("s*") if (f / "diagnose.json").exists())
        if (folder / "diagnose.json").exists():
            folders = [folder]
        if folders:
            rows.append(row(folders, name, flags))
    out = ROOT / "results" / "paper95" / f"screen-{scale}.json"
    out.write_text(json.dumps({"scale": scale, "candidates": rows}, indent=1) + "\n")
    table = markdown(rows)
    print(table)
    if docs:
        write_into_docs(scale, table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
