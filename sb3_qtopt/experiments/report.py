"""Turn a sweep's logs into ``docs/results/``: CSV, Table-1 analog, learning curves, Q curves, paper beside ours.

Usage::

    python -m sb3_qtopt.experiments.report logs/sweeps/cpu --out docs/results/

Reads ``<sweep_dir>/runs/<method>/seed<k>/`` as written by :mod:`sb3_qtopt.experiments.sweep`. A run is
*complete* when its ``complete.json`` exists (the sweep's trial finished); otherwise, if an attempt has
evaluation rows, it is *partial* (running, or killed and waiting for its retry): partial runs are drawn in
the learning curves but left out of the tables. Expected runs (``--methods`` x seeds) with no complete
run are listed as missing.

Writes, under ``--out``:

- ``evaluations.csv``: every evaluation point of every run (complete and partial);
- ``runs.csv``: one row per run (status, final metrics, training wall-clock time);
- ``table1.csv`` and ``README.md``: the Table-1 analog (mean +- std over seeds of the final evaluation;
  IQM with 95% stratified-bootstrap intervals over the final evaluation episodes, rliable), the paper's
  table beside it, training time per method, missing and partial runs, reference policies;
- ``curves_<figure>.png``: return and task progress vs steps for the Fig. 6/7 (``table1``), Fig. 8, 9 and
  10 analogs, with the env's reference policies (``excavation_env.policies.evaluate_policy`` on the
  evaluation landscapes, cached in ``reference_policies.json``) as horizontal lines;
- ``q_estimates.png``: the Fig. 11 analog, Q of the fixed initial states vs the return obtained from them;
- ``qmap_<method>.png``: the Fig. 13 analog for the first complete run of the proposed method
  (:mod:`sb3_qtopt.experiments.qmap`), unless ``--no-qmap``.
"""

from __future__ import annotations

import argparse
import ast
import glob
import json
import os
import sys
import warnings
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments.protocols import FIGURES, METHODS, PROTOCOLS, expand_methods

#: Table 1 of the paper (after 250k steps, 5 seeds; mean +- std).
PAPER_TABLE1 = {
    "qtopt_maxmin_cat": {"task_progress": "94.8 ± 2.7", "return": "21.8 ± 3.0", "time_h": "21", "success": "72.0 ± 11.7"},
    "qtopt": {"task_progress": "85.0 ± 5.9", "return": "18.0 ± 3.8", "time_h": "15", "success": "62.0 ± 16.0"},
    "td3": {"task_progress": "63.4 ± 12.9", "return": "9.0 ± 6.6", "time_h": "11.5", "success": "0 ± 0.0"},
    "sac": {"task_progress": "67.8 ± 2.9", "return": "8.1 ± 1.4", "time_h": "12", "success": "0 ± 0.0"},
}
REFERENCE_POLICIES = ("random", "scripted", "greedy")
CURVE_FIGURES = ("table1", "fig8", "fig9", "fig10")


@dataclass
class Run:
    """One (method, seed) of a sweep and where its files are."""

    method: str
    seed: int
    status: str  # "complete" or "partial"
    trial: int
    folder: str  # the folder holding task_eval.csv
    wall_time_s: float | None = None
    spec: dict[str, Any] = field(default_factory=dict)

    @property
    def model_path(self) -> str | None:
        paths = sorted(glob.glob(os.path.join(self.folder, "*.zip")))
        return paths[0] if paths else None


def discover_runs(sweep_dir: str) -> list[Run]:
    """Complete and partial runs under ``<sweep_dir>/runs``."""
    runs = []
    for seed_dir in sorted(glob.glob(os.path.join(sweep_dir, "runs", "*", "seed*"))):
        method = os.path.basename(os.path.dirname(seed_dir))
        seed = int(os.path.basename(seed_dir)[len("seed") :])
        marker_path = os.path.join(seed_dir, "complete.json")
        if os.path.exists(marker_path):
            with open(marker_path) as file:
                marker = json.load(file)
            csvs = glob.glob(os.path.join(seed_dir, marker["run_dir"], "**", "task_eval.csv"), recursive=True)
            if csvs:
                runs.append(
                    Run(
                        method,
                        seed,
                        "complete",
                        int(marker["trial_number"]),
                        os.path.dirname(csvs[0]),
                        float(marker["wall_time_s"]),
                        marker.get("spec", {}),
                    )
                )
                continue
        # No finished attempt: the newest attempt with evaluation rows, if any.
        attempts = sorted(glob.glob(os.path.join(seed_dir, "trial*")), key=lambda p: int(os.path.basename(p)[len("trial") :]))
        for attempt in reversed(attempts):
            csvs = glob.glob(os.path.join(attempt, "**", "task_eval.csv"), recursive=True)
            if csvs and os.path.getsize(csvs[0]) > 0:
                runs.append(
                    Run(method, seed, "partial", int(os.path.basename(attempt)[len("trial") :]), os.path.dirname(csvs[0]))
                )
                break
    return runs


def load_evaluations(runs: list[Run]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(every evaluation point, every evaluation episode) of the runs, tagged with method/seed/status."""
    summaries, episodes = [], []
    for run in runs:
        tags = {"method": run.method, "seed": run.seed, "status": run.status, "trial": run.trial}
        summary = pd.read_csv(os.path.join(run.folder, "task_eval.csv"))
        summaries.append(summary.assign(**tags))
        episodes_path = os.path.join(run.folder, "task_eval_episodes.csv")
        if os.path.exists(episodes_path):
            episodes.append(pd.read_csv(episodes_path).assign(**tags))
    columns = ["method", "seed", "status", "trial"]
    summary_df = pd.concat(summaries, ignore_index=True) if summaries else pd.DataFrame(columns=[*columns, "timesteps"])
    episode_df = pd.concat(episodes, ignore_index=True) if episodes else pd.DataFrame(columns=[*columns, "timesteps", "kind"])
    return summary_df, episode_df


def run_table(runs: list[Run], evaluations: pd.DataFrame) -> pd.DataFrame:
    """One row per run: final evaluation and training time (wall clock minus evaluation time)."""
    rows = []
    for run in runs:
        points = evaluations[(evaluations.method == run.method) & (evaluations.seed == run.seed)]
        last = points.sort_values("timesteps").iloc[-1]
        rows.append(
            {
                "method": run.method,
                "seed": run.seed,
                "status": run.status,
                "trial": run.trial,
                "timesteps": int(last.timesteps),
                "return": float(last.mean_return),
                "task_progress": float(last.mean_task_progress),
                "success_rate": float(last.success_rate),
                "q_estimate": float(last.q_estimate),
                "train_time_s": float(last.wall_time_s - last.eval_time_total_s),
                "steps_per_s": float(last.timesteps / max(last.wall_time_s - last.eval_time_total_s, 1e-9)),
                "run_wall_time_s": run.wall_time_s if run.wall_time_s is not None else float("nan"),
            }
        )
    return pd.DataFrame(rows)


def _stratified_bootstrap_iqm(scores: np.ndarray, reps: int, seed: int) -> tuple[float, float, float]:
    """IQM and its 95% percentile interval, resampling runs independently for each task (episode).

    Used when ``rliable.library.get_interval_estimates`` cannot run: rliable 1.2 passes ``random_state``
    to ``arch``'s bootstrap, which arch 8 no longer accepts, and arch 7 does not import with pandas 3.
    Same estimator as rliable's ``StratifiedBootstrap`` (``task_bootstrap=False``, percentile method).
    """
    from rliable import metrics
    from scipy.stats import trim_mean

    rng = np.random.default_rng(seed)
    n_runs, n_tasks = scores.shape
    # All replicates at once: (reps, n_runs, n_tasks) indices into the runs of each task column.
    idx = rng.integers(0, n_runs, size=(reps, n_runs, n_tasks))
    samples = np.take_along_axis(np.broadcast_to(scores, (reps, n_runs, n_tasks)), idx, axis=1)
    estimates = trim_mean(samples.reshape(reps, -1), proportiontocut=0.25, axis=1)  # = aggregate_iqm per replicate
    low, high = np.percentile(estimates, [2.5, 97.5])
    return float(metrics.aggregate_iqm(scores)), float(low), float(high)


def iqm_with_ci(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float, str]:
    """IQM over a (runs x tasks) score matrix with a 95% stratified-bootstrap interval; and how it was computed."""
    try:
        from rliable import library as rly
        from rliable import metrics

        point, interval = rly.get_interval_estimates(
            {"m": scores},
            lambda x: np.array([metrics.aggregate_iqm(x)]),
            reps=reps,
            random_state=np.random.RandomState(seed),
        )
        return float(point["m"][0]), float(interval["m"][0, 0]), float(interval["m"][1, 0]), "rliable"
    except (ImportError, TypeError):
        return (*_stratified_bootstrap_iqm(scores, reps, seed), "rliable.metrics.aggregate_iqm + numpy bootstrap")


def table1(run_df: pd.DataFrame, episodes: pd.DataFrame, methods: list[str]) -> tuple[pd.DataFrame, str]:
    """The Table-1 analog over complete runs: mean +- std over seeds, IQM [95% CI] over final episodes."""
    rows, how = [], ""
    complete = run_df[run_df.status == "complete"] if len(run_df) else run_df
    for method in methods:
        runs = complete[complete.method == method] if len(complete) else complete
        row: dict[str, Any] = {"method": method, "label": METHODS[method]["label"], "n_seeds": len(runs)}
        if len(runs):
            for key, scale in (("task_progress", 100.0), ("return", 1.0), ("success_rate", 100.0)):
                values = runs[key].to_numpy() * scale
                row[f"{key}_mean"] = float(values.mean())
                row[f"{key}_std"] = float(values.std())
            row["train_time_h"] = float(runs.train_time_s.mean() / 3600)
            row["steps_per_s"] = float(runs.steps_per_s.mean())
            row["timesteps"] = int(runs.timesteps.min())
            final = []
            for _, run in runs.iterrows():
                eps = episodes[
                    (episodes.method == method)
                    & (episodes.seed == run.seed)
                    & (episodes.kind == "eval")
                    & (episodes.timesteps == run.timesteps)
                ].sort_values("episode")
                final.append(eps)
            n_tasks = min(len(e) for e in final)
            if n_tasks > 0:
                for key, column, scale in (("return", "return", 1.0), ("task_progress", "task_progress", 100.0)):
                    scores = np.stack([e[column].to_numpy(dtype=float)[:n_tasks] * scale for e in final])
                    point, low, high, how = iqm_with_ci(scores)
                    row[f"{key}_iqm"], row[f"{key}_iqm_low"], row[f"{key}_iqm_high"] = point, low, high
        rows.append(row)
    return pd.DataFrame(rows), how


# -------------------------------------------------------------------------------------------- plots
def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _curve(ax: Any, evaluations: pd.DataFrame, method: str, column: str, scale: float, color: Any) -> bool:
    data = evaluations[evaluations.method == method]
    if data.empty:
        return False
    grouped = data.groupby("timesteps")[column]
    mean, std, count = grouped.mean() * scale, grouped.std(ddof=0) * scale, grouped.count()
    n_runs = data.seed.nunique()
    partial = (data.status == "partial").any()
    label = f"{METHODS[method]['label']} (n={n_runs}{', incl. partial' if partial else ''})"
    ax.plot(mean.index, mean.values, color=color, label=label)
    ax.fill_between(mean.index, (mean - std).values, (mean + std).values, color=color, alpha=0.2, linewidth=0)
    # Where fewer runs than the total contribute (partial runs), the mean is over fewer seeds: mark it.
    thin = count < n_runs
    if thin.any():
        ax.plot(mean.index[thin], mean.values[thin], linestyle="none", marker=".", color=color, markersize=3)
    return True


def plot_curves(evaluations: pd.DataFrame, figure: str, references: dict[str, dict[str, float]], path: str) -> bool:
    """Return and task progress vs steps for the methods of ``figure``; False if none has data."""
    plt = _plt()
    methods = FIGURES[figure]["methods"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    colors = plt.get_cmap("tab10")
    drawn = False
    for i, method in enumerate(methods):
        drawn |= _curve(axes[0], evaluations, method, "mean_return", 1.0, colors(i))
        _curve(axes[1], evaluations, method, "mean_task_progress", 100.0, colors(i))
    if not drawn:
        plt.close(fig)
        return False
    styles = {"random": ":", "scripted": "--", "greedy": "-."}
    for name, ref in references.items():
        for ax, key, scale in ((axes[0], "mean_return", 1.0), (axes[1], "mean_task_progress", 100.0)):
            ax.axhline(ref[key] * scale, color="gray", linestyle=styles.get(name, "--"), linewidth=1, label=f"{name} policy")
    axes[0].set(xlabel="environment steps", ylabel="evaluation return", title="Return")
    axes[1].set(xlabel="environment steps", ylabel="task progress [%]", title="Task progress")
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(FIGURES[figure]["title"] + " (mean ± std over seeds)")
    fig.tight_layout(rect=(0, 0.06 + 0.035 * ((len(labels) + 2) // 3), 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_q_estimates(evaluations: pd.DataFrame, path: str) -> bool:
    """Fig. 11 analog: Q of the fixed initial states vs the (discounted / undiscounted) return obtained."""
    plt = _plt()
    methods = [m for m in FIGURES["fig11"]["methods"] if (evaluations.method == m).any()]
    if not methods:
        return False
    fig, axes = plt.subplots(1, len(methods), figsize=(max(7.0, 3.6 * len(methods)), 3.8), sharey=True, squeeze=False)
    for ax, method in zip(axes[0], methods, strict=True):
        data = evaluations[evaluations.method == method].groupby("timesteps")
        for column, style, label in (
            ("q_estimate", "-", "Q estimate  min_i Q_i(s0, a*)"),
            ("q_states_discounted_return", "--", "discounted return obtained"),
            ("q_states_return", ":", "return obtained"),
        ):
            mean = data[column].mean()
            std = data[column].std(ddof=0)
            ax.plot(mean.index, mean.values, style, color="C0" if column == "q_estimate" else "C1", label=label)
            ax.fill_between(
                mean.index,
                (mean - std).values,
                (mean + std).values,
                alpha=0.15,
                linewidth=0,
                color="C0" if column == "q_estimate" else "C1",
            )
        ax.set(title=METHODS[method]["label"], xlabel="environment steps")
        ax.title.set_fontsize(8)
    axes[0][0].set_ylabel("value of the 20 initial states")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Fig. 11 analog: Q of the initial states vs return obtained (mean ± std over seeds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ------------------------------------------------------------------------------- reference policies
_REFERENCE_SCRIPT = """
import ast, json, sys
from excavation_env.policies import evaluate_policy
kwargs = ast.literal_eval(sys.argv[1])
print(json.dumps({name: evaluate_policy(name, n_episodes=int(sys.argv[2]), seed=int(sys.argv[3]), **kwargs)
                  for name in sys.argv[4:]}))
"""


def _reference_policies_in(code_dir: str, env_kwargs: dict[str, Any], n_episodes: int, seed: int) -> dict[str, Any]:
    """Evaluate the reference policies with the env code the sweep ran on (its ``--snapshot-code`` copy)."""
    import subprocess

    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (code_dir, os.environ.get("PYTHONPATH")) if p)}
    argv = [sys.executable, "-c", _REFERENCE_SCRIPT, repr(env_kwargs), str(n_episodes), str(seed), *REFERENCE_POLICIES]
    result = subprocess.run(argv, env=environment, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def reference_policies(
    env_kwargs: dict[str, Any], n_episodes: int, seed: int, cache_path: str, code_dir: str | None = None
) -> dict[str, dict[str, float]]:
    """The env's reference policies on the evaluation landscapes (``reset(seed=seed + i)``), cached in JSON.

    With ``code_dir`` (a sweep's code snapshot), the env code of that snapshot is used, in a subprocess.
    """
    cache: dict[str, Any] = {}
    if os.path.exists(cache_path):
        with open(cache_path) as file:
            cache = json.load(file)
    key = f"env_kwargs={sorted((k, repr(v)) for k, v in env_kwargs.items())}|n_episodes={n_episodes}|seed={seed}"
    if key not in cache:
        if code_dir is not None and os.path.isdir(code_dir):
            cache[key] = _reference_policies_in(code_dir, env_kwargs, n_episodes, seed)
        else:
            from excavation_env.policies import evaluate_policy

            cache[key] = {
                name: evaluate_policy(name, n_episodes=n_episodes, seed=seed, **env_kwargs) for name in REFERENCE_POLICIES
            }
        with open(cache_path, "w") as file:
            json.dump(cache, file, indent=2)
    return cache[key]


def action_diagnostics(runs: list[Run], env_kwargs: dict[str, Any], n_states: int, eval_seed: int) -> pd.DataFrame:
    """Deterministic actions of each complete run's final model on the first evaluation landscapes.

    Shows how a policy collapsed, if it did: the fraction of action components at the bounds of the box
    (``abs(a) > 0.99``, a saturated tanh actor) and the spread of the actions over the states.
    """
    import gymnasium as gym

    from sb3_qtopt.experiments.qmap import load_model

    rows = []
    env = gym.make("Excavation-v0", **env_kwargs)
    for run in runs:
        if run.status != "complete" or run.model_path is None:
            continue
        algo = METHODS[run.method]["algo"] if run.method in METHODS else None
        model = load_model(run.model_path, algo)
        actions = np.stack([model.predict(env.reset(seed=eval_seed + i)[0], deterministic=True)[0] for i in range(n_states)])
        rows.append(
            {
                "method": run.method,
                "seed": run.seed,
                "at_bounds": float((np.abs(actions) > 0.99).mean()),
                "action_std_over_states": float(actions.std(axis=0).mean()),
                "first_action": np.array2string(actions[0], precision=2),
            }
        )
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------- markdown
def _pm(row: pd.Series, key: str, digits: int = 1) -> str:
    if pd.isna(row.get(f"{key}_mean", np.nan)):
        return "-"
    return f"{row[f'{key}_mean']:.{digits}f} ± {row[f'{key}_std']:.{digits}f}"


def _iqm(row: pd.Series, key: str, digits: int = 1) -> str:
    if pd.isna(row.get(f"{key}_iqm", np.nan)):
        return "-"
    return f"{row[f'{key}_iqm']:.{digits}f} [{row[f'{key}_iqm_low']:.{digits}f}, {row[f'{key}_iqm_high']:.{digits}f}]"


def write_markdown(
    path: str,
    sweep_dir: str,
    command: str,
    protocol_name: str,
    protocol: dict[str, Any],
    table: pd.DataFrame,
    iqm_how: str,
    run_df: pd.DataFrame,
    expected: list[tuple[str, int]],
    references: dict[str, dict[str, float]],
    figures: list[tuple[str, str]],  # ("title | command that made it" or "title", file)
    notes: list[str] | None = None,
    actions: pd.DataFrame | None = None,
) -> None:
    complete = set() if run_df.empty else {(r.method, r.seed) for r in run_df.itertuples() if r.status == "complete"}
    partial = [] if run_df.empty else [r for r in run_df.itertuples() if r.status == "partial"]
    missing = [(m, s) for m, s in expected if (m, s) not in complete]
    lines = [
        "# Results: the paper's comparison on Excavation-v0",
        "",
        f"Generated {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC from `{sweep_dir}` by",
        "",
        f"    {command}",
        "",
        f"Protocol `{protocol_name}`: {protocol.get('description', '(unknown)')}",
        "",
        f"Runs: {len(complete)} of {len(expected)} expected complete"
        + (f"; {len(partial)} partial (in the curves only)" if partial else "")
        + (f"; missing: {', '.join(f'{m}/seed{s}' for m, s in missing)}" if missing else "; none missing")
        + ".",
        "",
    ]
    for r in partial:
        lines.append(f"- partial: {r.method}/seed{r.seed} (trial {r.trial}) reached {r.timesteps} steps")
    if partial:
        lines.append("")
    lines += [
        "## Table 1 analog (final evaluation, complete runs)",
        "",
        "Mean ± std over seeds of the last evaluation (10 deterministic episodes on fixed landscapes); "
        "training time (and steps/s, over the whole run including the random steps before learning_starts) excludes "
        "evaluation. The paper's numbers (250k steps, 5 seeds, GPU) are beside ours.",
        "",
        "| method | seeds | steps | task progress [%] | paper | return | paper "
        "| train time [h] | paper [h] | steps/s | success [%] | paper |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for _, row in table.iterrows():
        paper = PAPER_TABLE1.get(row.method, {})
        time_h = "-" if pd.isna(row.get("train_time_h", np.nan)) else f"{row.train_time_h:.2f}"
        steps = "-" if pd.isna(row.get("timesteps", np.nan)) else f"{int(row.timesteps):,}"
        speed = "-" if pd.isna(row.get("steps_per_s", np.nan)) else f"{row.steps_per_s:.1f}"
        lines.append(
            f"| {row.label} | {row.n_seeds} | {steps} | {_pm(row, 'task_progress')} | {paper.get('task_progress', '')} "
            f"| {_pm(row, 'return', 2)} | {paper.get('return', '')} | {time_h} | {paper.get('time_h', '')} | {speed} "
            f"| {_pm(row, 'success_rate')} | {paper.get('success', '')} |"
        )
    lines += [
        "",
        "IQM with 95% stratified-bootstrap interval over (seeds x final evaluation episodes), "
        f"computed with {iqm_how or 'rliable'}:",
        "",
        "| method | return IQM [95% CI] | task progress IQM [%] [95% CI] |",
        "|---|---|---|",
    ]
    for _, row in table.iterrows():
        lines.append(f"| {row.label} | {_iqm(row, 'return', 2)} | {_iqm(row, 'task_progress')} |")
    if references:
        lines += [
            "",
            "## Reference policies of the environment (same env kwargs, landscapes of the evaluation episodes)",
            "",
            "| policy | episodes | return | task progress [%] | success [%] |",
            "|---|---|---|---|---|",
        ]
        for name, ref in references.items():
            lines.append(
                f"| {name} | {ref['n_episodes']} | {ref['mean_return']:.2f} ± {ref['std_return']:.2f} "
                f"| {100 * ref['mean_task_progress']:.1f} ± {100 * ref['std_task_progress']:.1f} "
                f"| {100 * ref['success_rate']:.0f} |"
            )
    if not run_df.empty:
        lines += [
            "",
            "## Every run",
            "",
            "| method | seed | status | trial | steps | return | task progress [%] | success [%] | Q(s0) | train time [min] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for _, r in run_df.sort_values(["method", "seed"]).iterrows():
            lines.append(
                f"| {r.method} | {r.seed} | {r.status} | {r.trial} | {r.timesteps} | {r['return']:.2f} "
                f"| {100 * r.task_progress:.1f} "
                f"| {100 * r.success_rate:.0f} | {r.q_estimate:.2f} | {r.train_time_s / 60:.1f} |"
            )
    if actions is not None and not actions.empty:
        lines += [
            "",
            "## Actions of the final policies on the first evaluation landscapes",
            "",
            "Fraction of action components at the box bounds (abs(a) > 0.99) and mean std of the actions over the "
            "landscapes: a saturated actor gives 1.0 and 0.0.",
            "",
            "| method | seed | at bounds | std over states | action on landscape 0 |",
            "|---|---|---|---|---|",
        ]
        for _, r in actions.sort_values(["method", "seed"]).iterrows():
            lines.append(
                f"| {r.method} | {r.seed} | {r.at_bounds:.2f} | {r.action_std_over_states:.3f} | `{r.first_action}` |"
            )
    if notes:
        lines += ["", "## Notes", "", *[f"- {note}" for note in notes]]
    if figures:
        lines += ["", "## Figures", ""]
        for title, file in figures:
            title, _, made_by = title.partition(" | ")
            lines += [f"### {title}", "", f"![{title}]({file})", "", f"Made by `{made_by or command}`.", ""]
    with open(path, "w") as out:
        out.write("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------------- CLI
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir")
    parser.add_argument("--out", default="docs/results")
    parser.add_argument("--methods", nargs="+", default=["table1"], help="expected methods (names, figure groups, 'all')")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="expected seeds (default: the protocol's)")
    parser.add_argument("--protocol", default=None, help="default: read from the complete runs, else 'cpu'")
    parser.add_argument("--reference-episodes", type=int, default=20, help="episodes per reference policy (0: none)")
    parser.add_argument("--no-qmap", action="store_true")
    parser.add_argument(
        "--action-states", type=int, default=10, help="evaluation landscapes for the action diagnostics (0: none)"
    )
    args = parser.parse_args(argv)

    if not os.path.isdir(args.sweep_dir):
        raise ValueError(f"sweep_dir {args.sweep_dir!r} is not a folder")
    os.makedirs(args.out, exist_ok=True)
    runs = discover_runs(args.sweep_dir)
    evaluations, episodes = load_evaluations(runs)
    stored = sorted(glob.glob(os.path.join(args.sweep_dir, "protocol_*.json")))
    default_name = os.path.basename(stored[0])[len("protocol_") : -len(".json")] if stored else "cpu"
    protocol_name: str = args.protocol or next((str(r.spec["protocol"]) for r in runs if r.spec.get("protocol")), default_name)
    protocol_path = os.path.join(args.sweep_dir, f"protocol_{protocol_name}.json")
    if os.path.exists(protocol_path):  # the definition the sweep was enqueued with, not today's
        with open(protocol_path) as file:
            protocol = json.load(file)
    else:
        protocol = PROTOCOLS.get(protocol_name, PROTOCOLS["cpu"])
    seeds = args.seeds if args.seeds is not None else protocol["seeds"]
    methods = expand_methods(args.methods)
    expected = [(m, s) for m in methods for s in seeds]

    evaluations.to_csv(os.path.join(args.out, "evaluations.csv"), index=False)
    run_df = run_table(runs, evaluations) if runs else pd.DataFrame()
    run_df.to_csv(os.path.join(args.out, "runs.csv"), index=False)
    table_methods = [m for m in dict.fromkeys(methods + sorted({r.method for r in runs})) if m in METHODS]
    table, iqm_how = table1(
        run_df if not run_df.empty else pd.DataFrame(columns=["status", "method"]), episodes, table_methods
    )
    table.to_csv(os.path.join(args.out, "table1.csv"), index=False)

    env_kwargs = next((r.spec for r in runs if r.spec), {}).get("env_kwargs_repr")
    env_kwargs = {k: ast.literal_eval(v) for k, v in env_kwargs.items()} if env_kwargs else dict(protocol["env_kwargs"])
    # JSON turned tuples into lists: give the env (and the reference cache key) the tuples the runs had.
    env_kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in env_kwargs.items()}
    references: dict[str, dict[str, float]] = {}
    if args.reference_episodes > 0:
        from sb3_qtopt.experiments.callbacks import TaskEvalCallback

        eval_seed = TaskEvalCallback().eval_seed
        references = reference_policies(
            env_kwargs,
            args.reference_episodes,
            eval_seed,
            os.path.join(args.out, "reference_policies.json"),
            code_dir=os.path.join(args.sweep_dir, "code"),
        )

    figures: list[tuple[str, str]] = []
    notes: list[str] = []
    actions = pd.DataFrame()
    if args.action_states > 0 and runs:
        from sb3_qtopt.experiments.callbacks import TaskEvalCallback

        try:
            actions = action_diagnostics(runs, env_kwargs, args.action_states, TaskEvalCallback().eval_seed)
        except Exception as error:  # diagnostics must not lose the rest of the report
            notes.append(f"Action diagnostics failed: {error!r}")
        actions.to_csv(os.path.join(args.out, "actions.csv"), index=False)
    for figure in CURVE_FIGURES:
        name = f"curves_{figure}.png"
        wanted = FIGURES[figure]["methods"]
        present = [m for m in wanted if not evaluations.empty and (evaluations.method == m).any()]
        if len(present) < 2:  # a comparison of one method with nothing says nothing
            absent = ", ".join(m for m in wanted if m not in present)
            notes.append(f"{FIGURES[figure]['title']}: not drawn, no runs of {absent}.")
            continue
        if plot_curves(evaluations, figure, references, os.path.join(args.out, name)):
            title = FIGURES[figure]["title"]
            missing_methods = [m for m in wanted if m not in present]
            suffix = f" (no runs of {', '.join(missing_methods)})" if missing_methods else ""
            figures.append((title + suffix, name))
    if not evaluations.empty and plot_q_estimates(evaluations, os.path.join(args.out, "q_estimates.png")):
        figures.append((FIGURES["fig11"]["title"], "q_estimates.png"))
    if not args.no_qmap:
        proposed = next((r for r in runs if r.method == "qtopt_maxmin_cat" and r.status == "complete" and r.model_path), None)
        if proposed is not None:
            from sb3_qtopt.experiments import qmap

            name = "qmap_qtopt_maxmin_cat.png"
            qmap_argv = [str(proposed.model_path), "--algo", "qtopt", "--states", "1000000:0", "1000000:4", "1000001:8"]
            try:
                qmap.main([*qmap_argv, "--out", os.path.join(args.out, name)])
            except Exception as error:  # a broken model must not lose the rest of the report
                notes.append(f"The Fig. 13 analog could not be drawn from {proposed.model_path}: {error!r}")
            else:
                figures.append(
                    (
                        "Fig. 13 analog: max over a3 of min_i Q_i(s, a) over (a1, a2), proposed method, seed "
                        f"{proposed.seed} | python -m sb3_qtopt.experiments.qmap {' '.join(qmap_argv)}",
                        name,
                    )
                )
        else:
            notes.append("No complete run of qtopt_maxmin_cat with a saved model: no Fig. 13 analog.")

    command = "python -m sb3_qtopt.experiments.report " + " ".join(argv if argv is not None else sys.argv[1:])
    write_markdown(
        os.path.join(args.out, "README.md"),
        args.sweep_dir,
        command,
        protocol_name,
        protocol,
        table,
        iqm_how,
        run_df,
        expected,
        references,
        figures,
        notes,
        actions,
    )
    print(f"Wrote {args.out}/README.md: {len(runs)} runs found, {len(expected)} expected")
    return 0


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        sys.exit(main())
