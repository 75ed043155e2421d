"""The figure a command draws when it ends: ``python -m figures.draw PATH``.

``PATH`` is what the command wrote: a run directory (the paper's Figure 1, with the
optima's lines from its ``benchmarks.json``), a study's ``study.json`` or a sweep's
``sweep.csv``. Prints the figure's path. ``train.dqn``, ``train.study`` and
``train.sweep`` run it in a child process (:func:`train.run.plots.draw_figure`), so that
the trainer imports nothing of figures/ and the figures stay the one place that draws.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("path", type=Path, help="a run directory, a study.json or a sweep.csv")
    path = p.parse_args(argv).path
    if path.is_dir():
        from figures import figure1

        figure1.main([str(path)])
    elif path.suffix == ".csv":
        from figures import sweep

        sweep.main([str(path)])
    else:
        from figures import study

        study.main([str(path)])


if __name__ == "__main__":
    main()
