"""The report's figures, and a headless plotting command for RL Zoo log folders (issues #11 and #13).

Every function here draws with matplotlib's file-only ``Agg`` backend (seaborn for the curves) and writes a
PNG; nothing opens a window, so they work the same on a machine without a display, and the command
prints the path of every file it wrote.

``python -m rl_zoo3.plots.plot_train ...`` ends with ``plt.show()``, which on a machine without a display
returns at once and shows nothing. This module's command runs the Zoo's script with a ``show`` that saves
(:func:`zoo_plot_train`), and adds the evaluation curves of
:class:`~sb3_qtopt.experiments.callbacks.TaskEvalCallback` where a run has them::

    python -m sb3_qtopt.experiments.plots -a qtopt -e Excavation-v0 -f logs/ --out plots/
    # Wrote plots/train_reward_qtopt_Excavation-v0.png
    # Wrote plots/task_eval_qtopt_Excavation-v0.png

The runs of a sweep also write SB3's ``evaluations.npz``, which the Zoo's ``rl_zoo3.plots.all_plots`` reads.
"""

from __future__ import annotations

import argparse
import glob
import os
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments.protocols import FIGURES, METHODS


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")  # files only: never a window, also without a display
    import matplotlib.pyplot as plt

    return plt


def _std0(values: pd.Series) -> tuple[float, float]:
    """Mean +- the population std (ddof=0), the spread the report's tables give; seaborn's "sd" uses ddof=1."""
    mean, std = float(np.mean(values)), float(np.std(values))
    return mean - std, mean + std


def _label(method: str) -> str:
    return METHODS[method]["label"] if method in METHODS else method


def plot_curves(evaluations: pd.DataFrame, figure: str, references: dict[str, dict[str, float]], path: str) -> bool:
    """Return and task progress vs steps for the methods of ``figure``, mean +- std over seeds.

    Where fewer seeds than a method's total contribute (partial runs), dots mark the points.

    :param evaluations: the evaluation points (:func:`sb3_qtopt.experiments.runs.load_evaluations`).
    :param figure: a key of :data:`sb3_qtopt.experiments.protocols.FIGURES`.
    :param references: reference policy name -> summary (horizontal lines).
    :param path: the PNG to write.
    :return: False (and no file) if none of the figure's methods has data.
    """
    import seaborn as sns

    plt = _plt()
    methods = [m for m in FIGURES[figure]["methods"] if not evaluations.empty and (evaluations.method == m).any()]
    if not methods:
        return False
    colors = plt.get_cmap("tab10")
    labels, palette = {}, {}
    data = []
    for i, method in enumerate(FIGURES[figure]["methods"]):
        if method not in methods:
            continue
        rows = evaluations[evaluations.method == method]
        partial = (rows.status == "partial").any()
        labels[method] = f"{_label(method)} (n={rows.seed.nunique()}{', incl. partial' if partial else ''})"
        palette[labels[method]] = colors(i)
        data.append(rows.assign(curve=labels[method], task_progress_pct=rows.mean_task_progress * 100.0))
    frame = pd.concat(data, ignore_index=True)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, column in ((axes[0], "mean_return"), (axes[1], "task_progress_pct")):
        sns.lineplot(
            data=frame,
            x="timesteps",
            y=column,
            hue="curve",
            hue_order=list(labels.values()),
            palette=palette,
            errorbar=_std0,
            err_kws={"alpha": 0.2, "linewidth": 0},
            ax=ax,
            legend=ax is axes[1],
        )
        for method in methods:
            rows = frame[frame.method == method]
            count = rows.groupby("timesteps")[column].count()
            thin = count[count < rows.seed.nunique()].index
            if len(thin):
                means = rows[rows.timesteps.isin(thin)].groupby("timesteps")[column].mean()
                ax.plot(means.index, means.values, linestyle="none", marker=".", color=palette[labels[method]], markersize=3)
    styles = {"random": ":", "scripted": "--", "greedy": "-."}
    for name, ref in references.items():
        for ax, key, scale in ((axes[0], "mean_return", 1.0), (axes[1], "mean_task_progress", 100.0)):
            ax.axhline(ref[key] * scale, color="gray", linestyle=styles.get(name, "--"), linewidth=1, label=f"{name} policy")
    axes[0].set(xlabel="environment steps", ylabel="evaluation return", title="Return")
    axes[1].set(xlabel="environment steps", ylabel="task progress [%]", title="Task progress")
    handles, names = axes[1].get_legend_handles_labels()
    if axes[1].get_legend() is not None:
        axes[1].get_legend().remove()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(FIGURES[figure]["title"] + " (mean ± std over seeds)")
    fig.tight_layout(rect=(0, 0.06 + 0.035 * ((len(names) + 2) // 3), 1, 1))
    _save(fig, path)
    return True


def q_estimate_methods(evaluations: pd.DataFrame) -> list[str]:
    """The methods with Q estimates in ``evaluations``: those of the paper's Fig. 11 first, then the others."""
    if evaluations.empty or "q_estimate" not in evaluations:
        return []
    present = set(evaluations.dropna(subset=["q_estimate"]).method)
    order = [*FIGURES["fig11"]["methods"], *METHODS, *sorted(present)]
    return [m for m in dict.fromkeys(order) if m in present]


def plot_q_estimates(evaluations: pd.DataFrame, path: str) -> bool:
    """Fig. 11 analog for every method with Q estimates: Q of the fixed initial states vs the return obtained.

    :param evaluations: the evaluation points.
    :param path: the PNG to write.
    :return: False (and no file) if no method has Q estimates.
    """
    plt = _plt()
    methods = q_estimate_methods(evaluations)
    if not methods:
        return False
    ncols = len(methods) if len(methods) <= 4 else 3
    nrows = -(-len(methods) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(max(7.0, 3.6 * ncols), 3.4 * nrows + 0.4), sharey=True, squeeze=False)
    for ax, method in zip(axes.flat, methods, strict=False):
        data = evaluations[evaluations.method == method].groupby("timesteps")
        for column, style, label in (
            ("q_estimate", "-", "Q estimate  min_i Q_i(s0, a*)"),
            ("q_states_discounted_return", "--", "discounted return obtained"),
            ("q_states_return", ":", "return obtained"),
        ):
            color = "C0" if column == "q_estimate" else "C1"
            mean, std = data[column].mean(), data[column].std(ddof=0)
            ax.plot(mean.index, mean.values, style, color=color, label=label)
            ax.fill_between(mean.index, (mean - std).values, (mean + std).values, alpha=0.15, linewidth=0, color=color)
        ax.set(
            title=f"{_label(method)} (n={evaluations[evaluations.method == method].seed.nunique()})",
            xlabel="environment steps",
        )
        ax.title.set_fontsize(8)
    for ax in list(axes.flat)[len(methods) :]:
        ax.set_visible(False)
    for row in axes:
        row[0].set_ylabel("value of the initial states")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Fig. 11 analog: Q of the initial states vs return obtained (mean ± std over seeds)", fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return True


def _save(fig: Any, path: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    _plt().close(fig)


# ------------------------------------------------------------------------------ RL Zoo log folders
def zoo_run_folders(exp_folder: str, algo: str, env_id: str) -> list[str]:
    """The Zoo's run folders ``<exp_folder>/<algo>/<env_id>_<n>/``, in the order of ``n``."""
    folders = [f for f in glob.glob(os.path.join(exp_folder, algo, f"{env_id}_*")) if os.path.isdir(f)]
    suffix = [os.path.basename(f)[len(env_id) + 1 :] for f in folders]
    return [f for _, f in sorted(zip([int(s) if s.isdigit() else -1 for s in suffix], folders, strict=True))]


def zoo_plot_train(
    exp_folder: str, algo: str, env_id: str, path: str, y_axis: str = "reward", episode_window: int = 100
) -> bool:
    """The RL Zoo's own training curves (``python -m rl_zoo3.plots.plot_train``), written to ``path``.

    A thin wrapper: the Zoo's script ends with ``plt.show()``, which shows nothing on a machine without a
    display, so here it saves the figure instead (matplotlib's ``Agg`` backend, ``show`` replaced for the
    call only). The Zoo draws a run only once it has ``episode_window`` training episodes.

    :return: False (and no file) if the Zoo drew no curve.
    """
    import importlib
    import sys
    from unittest import mock

    plt = _plt()
    plot_train = importlib.import_module("rl_zoo3.plots.plot_train")  # the module (rl_zoo3.plots exports the function)

    argv = ["plot_train", "-a", algo, "-e", env_id, "-f", exp_folder, "-y", y_axis, "-w", str(episode_window)]
    drawn: list[bool] = []

    def save(*args: Any, **kwargs: Any) -> None:
        figure = plt.gcf()
        drawn.append(any(ax.lines for ax in figure.axes))
        if drawn[-1]:
            _save(figure, path)
        else:
            plt.close(figure)

    with mock.patch.object(sys, "argv", argv), mock.patch.object(plt, "show", save):
        plot_train.plot_train()
    return bool(drawn and drawn[-1])


def plot_zoo_runs(
    exp_folder: str, algo: str, env_id: str, out_dir: str, y_axis: str = "reward", episode_window: int = 100
) -> list[str]:
    """Training curves (the Zoo's ``plot_train``, :func:`zoo_plot_train`) and TaskEvalCallback curves of Zoo runs.

    :param exp_folder: the Zoo's ``-f`` folder (``logs/``).
    :param algo: the algorithm (``qtopt``, ``td3``, ...).
    :param env_id: the env id.
    :param out_dir: folder of the PNG files.
    :param y_axis: training curve: ``"reward"``, ``"length"`` or ``"success"`` (``Monitor`` column ``is_success``).
    :param episode_window: rolling-mean window in episodes (the Zoo leaves out runs with fewer episodes).
    :return: the files written.
    """
    if y_axis not in ("reward", "length", "success"):
        raise ValueError(f"y_axis must be 'reward', 'length' or 'success', got {y_axis!r}")
    if isinstance(episode_window, bool) or not isinstance(episode_window, int) or episode_window < 1:
        raise ValueError(f"episode_window must be a positive integer, got {episode_window!r}")
    folders = zoo_run_folders(exp_folder, algo, env_id)
    if not folders:
        raise ValueError(f"No run folders {os.path.join(exp_folder, algo, env_id)}_<n>/ found")
    written = []
    path = os.path.join(out_dir, f"train_{y_axis}_{algo}_{env_id}.png")
    if zoo_plot_train(exp_folder, algo, env_id, path, y_axis, episode_window):
        written.append(path)
    else:
        print(f"No training curve: no run in {exp_folder}/{algo}/{env_id}_<n>/ has {episode_window} episodes (-w)")

    plt = _plt()
    evaluations = [
        pd.read_csv(os.path.join(f, "task_eval.csv")).assign(run=os.path.basename(f))
        for f in folders
        if os.path.exists(os.path.join(f, "task_eval.csv")) and os.path.getsize(os.path.join(f, "task_eval.csv")) > 0
    ]
    if evaluations:
        frame = pd.concat(evaluations, ignore_index=True)
        fig, axes = plt.subplots(1, 3, figsize=(14, 4))
        for ax, key, scale, label in (
            (axes[0], "mean_return", 1.0, "evaluation return"),
            (axes[1], "mean_task_progress", 100.0, "task progress [%]"),
            (axes[2], "success_rate", 100.0, "success rate [%]"),
        ):
            for run, rows in frame.groupby("run", sort=False):
                ax.plot(rows.timesteps, rows[key] * scale, marker=".", label=run)
            ax.set(xlabel="environment steps", ylabel=label)
            if scale == 100.0:  # a percentage: its whole range, also when every value is 0 (issue #26)
                ax.set_ylim(-2.0, 102.0)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"{algo} on {env_id}: deterministic evaluation (TaskEvalCallback)")
        fig.tight_layout()
        path = os.path.join(out_dir, f"task_eval_{algo}_{env_id}.png")
        _save(fig, path)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sb3_qtopt.experiments.plots",
        description="Training and evaluation curves of RL Zoo runs, written to PNG files (no display needed).",
    )
    parser.add_argument("-a", "--algo", required=True)
    parser.add_argument("-e", "--env", required=True)
    parser.add_argument("-f", "--exp-folder", required=True, help="the Zoo's log folder (-f of rl_zoo3.train)")
    parser.add_argument("--out", default=".", help="folder of the PNG files")
    parser.add_argument("-y", "--y-axis", choices=["reward", "length", "success"], default="reward")
    parser.add_argument("-w", "--episode-window", type=int, default=100)
    args = parser.parse_args(argv)
    written = plot_zoo_runs(args.exp_folder, args.algo, args.env, args.out, args.y_axis, args.episode_window)
    if not written:
        print(f"Nothing to plot: no Monitor or task_eval.csv data in {args.exp_folder}/{args.algo}/{args.env}_<n>/")
        return 1
    for path in written:
        print(f"Wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
