"""The RL Zoo's plot commands without a display: the figures go to files (#26)::

    python -m sb3_qtopt.zoo_plots plot_train -a qtopt -e Excavation-v0 -f logs/           # -> plots/plot_train_*.png
    python -m sb3_qtopt.zoo_plots all_plots -a qtopt td3 sac -e Excavation-v0 -f logs/    # -> plots/all_plots_*.png

Everything after the tool's name goes to ``rl_zoo3.plots.<tool>`` unchanged, except ``--save-dir DIR``
(default ``plots``). The Zoo's scripts end with ``plt.show()``, which on a machine without a display
(matplotlib's Agg backend) shows nothing and writes nothing, and neither has an option to save the figures;
this runs them on Agg and then saves every figure they drew as ``<DIR>/<tool>_<figure>.png``, printing
each path. For ``all_plots`` it also drops the algorithms of ``-a`` that have no run with the Zoo's evaluations
(``evaluations.npz``, written with ``--eval-freq`` > 0) under any ``-f`` folder (the Zoo lists them as
``0.0 +/- 0.0``), saying which, and adds ``--no-display``. Needs the ``plots`` extra.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from pathlib import Path

TOOLS = ("plot_train", "all_plots")
EVALUATIONS = "evaluations.npz (the Zoo's --eval-freq > 0)"


def _values(argv: list[str], *flags: str) -> list[str]:
    """The values after the first of ``flags`` in ``argv`` (up to the next option)."""
    for i, arg in enumerate(argv):
        if arg in flags:
            values = []
            for value in argv[i + 1 :]:
                if value.startswith("-"):
                    break
                values.append(value)
            return values
    return []


def _with_runs_only(argv: list[str]) -> list[str]:
    """``argv`` of all_plots with only those algorithms of ``-a`` that have a run ``<folder>/<algo>/<env>_<n>``
    with the Zoo's evaluations (``evaluations.npz``, which all_plots reads)."""
    algos, envs, folders = _values(argv, "-a", "--algos"), _values(argv, "-e", "--env"), _values(argv, "-f", "--exp-folders")
    trained = [
        algo
        for algo in algos
        if any(
            (run / "evaluations.npz").is_file() and any(run.name.startswith(f"{env}_") for env in envs)
            for folder in folders
            for run in (Path(folder) / algo.lower()).glob("*")
        )
    ]
    if not trained:
        raise SystemExit(f"no runs of {' '.join(algos)} on {' '.join(envs)} with {EVALUATIONS} under {' '.join(folders)}")
    if len(trained) < len(algos):
        missing = ", ".join(a for a in algos if a not in trained)
        print(f"[zoo_plots] no runs of {missing} with {EVALUATIONS} under {' '.join(folders)}: left out")
    flag = next(i for i, arg in enumerate(argv) if arg in ("-a", "--algos"))
    rest = argv[flag + 1 + len(algos) :]
    return [*argv[:flag], "-a", *trained, *rest, *([] if "--no-display" in argv else ["--no-display"])]


def main(argv: Sequence[str] | None = None) -> list[Path]:
    """Run the Zoo's plot tool ``argv[0]`` with the other arguments and save its figures; returns their paths."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in TOOLS:
        raise SystemExit(f"usage: python -m sb3_qtopt.zoo_plots {{{','.join(TOOLS)}}} [--save-dir DIR] ZOO_ARGS...")
    tool, rest = argv[0], argv[1:]
    save_dir = Path("plots")
    if "--save-dir" in rest:
        i = rest.index("--save-dir")
        save_dir = Path(rest[i + 1])
        del rest[i : i + 2]
    if tool == "all_plots":
        rest = _with_runs_only(rest)

    import matplotlib

    matplotlib.use("Agg")
    import importlib

    from matplotlib import pyplot as plt

    module = importlib.import_module(f"rl_zoo3.plots.{tool}")
    old_argv = sys.argv
    sys.argv = [f"rl_zoo3.plots.{tool}", *rest]
    try:
        getattr(module, tool)()
    finally:
        sys.argv = old_argv
    save_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for number in plt.get_fignums():
        figure = plt.figure(number)
        label = re.sub(r"[^A-Za-z0-9.-]+", "_", str(figure.get_label() or number)).strip("_")
        path = save_dir / f"{tool}_{label}.png"
        figure.savefig(path, dpi=100, bbox_inches="tight")
        print(f"Saved {path}")
        paths.append(path)
    plt.close("all")
    return paths


if __name__ == "__main__":
    main()
