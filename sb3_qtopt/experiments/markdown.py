"""The report's Markdown page (``README.md`` of the results folder); tables are written by ``DataFrame.to_markdown``."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any

import numpy as np
import pandas as pd

#: Table 1 of the paper (after 250k steps, 5 seeds; mean +- std).
PAPER_TABLE1 = {
    "qtopt_maxmin_cat": {"task_progress": "94.8 ± 2.7", "return": "21.8 ± 3.0", "time_h": "21", "success": "72.0 ± 11.7"},
    "qtopt": {"task_progress": "85.0 ± 5.9", "return": "18.0 ± 3.8", "time_h": "15", "success": "62.0 ± 16.0"},
    "td3": {"task_progress": "63.4 ± 12.9", "return": "9.0 ± 6.6", "time_h": "11.5", "success": "0 ± 0.0"},
    "sac": {"task_progress": "67.8 ± 2.9", "return": "8.1 ± 1.4", "time_h": "12", "success": "0 ± 0.0"},
}


@dataclass
class ReportContent:
    """Everything the page shows (the frames come from :mod:`sb3_qtopt.experiments.stats`)."""

    sweep_dir: str
    command: str
    protocol_name: str
    protocol: dict[str, Any]
    table: pd.DataFrame
    iqm_how: str
    run_df: pd.DataFrame
    expected: list[tuple[str, int]]
    references: dict[str, dict[str, Any]]
    figures: list[tuple[str, str]]  # ("title | command that made it" or "title", file)
    notes: list[str] = field(default_factory=list)
    actions: pd.DataFrame | None = None
    final: pd.DataFrame | None = None
    final_seed: int | None = None
    progress_times: pd.DataFrame | None = None
    q_gaps: pd.DataFrame | None = None
    env_id: str = "Excavation-v0"
    provenance: list[str] = field(default_factory=list)  # registration and code commits, CPU type
    seed_level: pd.DataFrame | None = None  # a registered comparison's seed-level statistics (rliable)


def _table(frame: pd.DataFrame) -> str:
    # strings as given: tabulate would otherwise re-format numbers ("3,500", "0.0 ± 0.0" stay as written)
    return str(frame.to_markdown(index=False, disable_numparse=True))


def _pm(row: pd.Series, key: str, digits: int = 1) -> str:
    if pd.isna(row.get(f"{key}_mean", np.nan)):
        return "-"
    return f"{row[f'{key}_mean']:.{digits}f} ± {row[f'{key}_std']:.{digits}f}"


def _interval(row: pd.Series, key: str, digits: int = 1, suffix: str = "_iqm") -> str:
    if pd.isna(row.get(f"{key}{suffix}", np.nan)):
        return "-"
    return (
        f"{row[f'{key}{suffix}']:.{digits}f} [{row[f'{key}{suffix}_low']:.{digits}f}, {row[f'{key}{suffix}_high']:.{digits}f}]"
    )


def _number(value: Any, fmt: str) -> str:
    return "-" if pd.isna(value) else format(value, fmt)


def _reached(rows: pd.DataFrame, column: str, fmt: str) -> str:
    """Mean over the seeds that reached the level; ``never`` if none did; ``(k/n seeds)`` if only some did."""
    row = rows.iloc[0]
    if row.n_reached == 0:
        return "never"
    value = _number(row[column], fmt)
    return value if row.n_reached == row.n_seeds else f"{value} ({row.n_reached}/{row.n_seeds} seeds)"


def _header(c: ReportContent) -> list[str]:
    complete = set() if c.run_df.empty else {(r.method, r.seed) for r in c.run_df.itertuples() if r.status == "complete"}
    partial = [] if c.run_df.empty else [r for r in c.run_df.itertuples() if r.status == "partial"]
    missing = [(m, s) for m, s in c.expected if (m, s) not in complete]
    lines = [
        f"# Results: the paper's comparison on {c.env_id}",
        "",
        f"Generated {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC from `{c.sweep_dir}` by",
        "",
        f"    {c.command}",
        "",
        f"Protocol `{c.protocol_name}`: {c.protocol.get('description', '(unknown)')}",
        "",
        *c.provenance,
        f"Runs: {len(complete)} of {len(c.expected)} expected complete"
        + (f"; {len(partial)} partial (in the curves only)" if partial else "")
        + (f"; missing: {', '.join(f'{m}/seed{s}' for m, s in missing)}" if missing else "; none missing")
        + ".",
        "",
    ]
    for r in partial:
        lines.append(f"- partial: {r.method}/seed{r.seed} (trial {r.trial}) reached {r.timesteps} steps")
    if partial:
        lines.append("")
    return lines


def _table1(c: ReportContent) -> list[str]:
    columns = [
        "method", "seeds", "steps", "task progress [%]", "paper", "return", "paper", "train time [h]", "paper [h]",
        "steps/s", "success [%]", "paper",
    ]  # fmt: skip
    rows = []
    for _, row in c.table.iterrows():
        paper = PAPER_TABLE1.get(row.method, {})
        rows.append(
            [
                row.label,
                str(row.n_seeds),
                "-" if pd.isna(row.get("timesteps", np.nan)) else f"{int(row.timesteps):,}",
                _pm(row, "task_progress"),
                paper.get("task_progress", ""),
                _pm(row, "return", 2),
                paper.get("return", ""),
                _number(row.get("train_time_h", np.nan), ".2f"),
                paper.get("time_h", ""),
                _number(row.get("steps_per_s", np.nan), ".1f"),
                _pm(row, "success_rate"),
                paper.get("success", ""),
            ]
        )
    iqm = [
        {
            "method": row.label,
            "return IQM [95% CI]": _interval(row, "return", 2),
            "task progress IQM [%] [95% CI]": _interval(row, "task_progress"),
        }
        for _, row in c.table.iterrows()
    ]
    return [
        "## Table 1 analog (final evaluation, complete runs)",
        "",
        f"Mean ± std over seeds of the last evaluation ({c.protocol.get('n_eval_episodes', 10)} deterministic episodes "
        "on fixed landscapes); "
        "training time (and steps/s, over the whole run including the random steps before learning_starts) excludes "
        "evaluation. The paper's numbers (250k steps, 5 seeds, GPU) are beside ours.",
        "",
        _table(pd.DataFrame(rows, columns=columns)),
        "",
        "IQM with 95% stratified-bootstrap interval over (seeds x final evaluation episodes), "
        f"computed with {c.iqm_how or 'rliable'}:",
        "",
        _table(pd.DataFrame(iqm)),
    ]


def _final(c: ReportContent) -> list[str]:
    if c.final is None or c.final.empty:
        return []
    first = int(c.final.n_episodes.max())
    landscapes = f"seeds {c.final_seed:,} to {c.final_seed + first - 1:,}" if c.final_seed is not None else "the same seeds"
    rows = [
        {
            "method": row.label,
            "seeds": str(row.n_seeds),
            "episodes": str(row.n_episodes),
            "return [95% CI]": _interval(row, "return", 2, ""),
            "task progress [%] [95% CI]": _interval(row, "task_progress", 1, ""),
            "success [%] [95% CI]": _interval(row, "success", 1, ""),
            "success per seed [%]": " / ".join(f"{s:.0f}" for s in row.success_per_seed),
            **(
                {
                    "task progress / planner's [%]": _number(row.task_progress_of_planner, ".0f"),
                    "success / planner's [%]": _number(row.success_of_planner, ".0f"),
                }
                if "task_progress_of_planner" in c.final
                else {}
            ),
        }
        for _, row in c.final.iterrows()
    ]
    planner = (
        " The planner policy is the level's practical ceiling (`excavation_env.planning.RolloutPlanner`, a search on "
        "the simulator itself); the last two columns give each row's mean task progress and success as a "
        "percentage of the planner's."
        if "task_progress_of_planner" in c.final
        else ""
    )
    return [
        "",
        "## Final evaluation on unseen landscapes",
        "",
        f"After training, every complete run's policy ran {first} deterministic episodes on landscapes that no "
        f"training or intermediate evaluation episode used ({landscapes}); the env's reference policies ran on the "
        "same landscapes. Mean over seeds x episodes with a 95% stratified-bootstrap interval over seeds and "
        f"landscapes (`task_bootstrap=True`, computed with {c.final['how'].iloc[0]}); a reference policy is one run. "
        "The bootstrap resamples the seeds within each landscape, so the interval mostly measures the spread "
        "over landscapes: a seed that fails on every landscape widens it little. With few seeds, the success "
        "per seed is the evidence about seed-to-seed spread." + planner,
        "",
        _table(pd.DataFrame(rows)),
    ]


def _seed_level(c: ReportContent) -> list[str]:
    if c.seed_level is None or c.seed_level.empty:
        return []
    lines = [
        "",
        "## Seed-level statistics (rliable)",
        "",
        "Each registered metric of every complete run (`last_*`: its last periodic evaluation; `final_*`: its "
        "final evaluation on unseen landscapes; one score per run): IQM and mean over seeds with 95% "
        "stratified-bootstrap intervals over seeds, and the probability of improvement P(a run of the row's "
        "method scores above a run of the column's), all computed with rliable.",
    ]
    for metric, table in c.seed_level.groupby("metric", sort=False):
        scale, unit = (1.0, "") if str(metric).endswith("return") else (100.0, " [%]")
        methods = list(table.method)
        rows = []
        for _, row in table.iterrows():
            entry = {
                "method": row.method,
                "seeds": str(row.n_seeds),
                "IQM [95% CI]": f"{scale * row.iqm:.1f} [{scale * row.iqm_low:.1f}, {scale * row.iqm_high:.1f}]",
                "mean [95% CI]": f"{scale * row['mean']:.1f} [{scale * row.mean_low:.1f}, {scale * row.mean_high:.1f}]",
            }
            for other in methods:
                if other != row.method:
                    p, low, high = (row[f"p_over_{other}{s}"] for s in ("", "_low", "_high"))
                    entry[f"P(> {other})"] = f"{p:.2f} [{low:.2f}, {high:.2f}]"
            rows.append(entry)
        lines += ["", f"`{metric}`{unit}:", "", _table(pd.DataFrame(rows))]
    return lines


def _progress_times(c: ReportContent) -> list[str]:
    if c.progress_times is None or c.progress_times.empty or not (c.progress_times.n_seeds > 0).any():
        return []
    thresholds = sorted(c.progress_times.threshold.unique())
    rows = []
    for method, group in c.progress_times.groupby("method", sort=False):
        if group.n_seeds.iloc[0] == 0:
            continue
        label = c.table.set_index("method").label.get(method, method) if not c.table.empty else method
        row = {"method": label, "seeds": str(group.n_seeds.iloc[0])}
        for threshold in thresholds:
            at = group[group.threshold == threshold]
            pct = f"{100 * threshold:.0f}%"
            row[f"steps to {pct}"] = _reached(at, "steps", ",.0f")
            row[f"wall-clock h to {pct}"] = _reached(at, "wall_h", ".2f")
            row[f"CPU h to {pct}"] = _reached(at, "cpu_h", ".2f")
        rows.append(row)
    return [
        "",
        "## Time to reach a task progress",
        "",
        f"The first periodic evaluation ({c.protocol.get('n_eval_episodes', 10)} deterministic episodes) whose mean "
        "task progress reaches the level: "
        "environment steps, wall-clock hours and CPU hours of the run's process there (both include the "
        "evaluations so far; CPU time, `cpu_time_s`, hardly depends on other jobs sharing the machine; '-' for "
        "runs logged before it was recorded). Mean over the seeds that reached it; 'never' if none did "
        "within the run.",
        "",
        _table(pd.DataFrame(rows)),
    ]


def _references(c: ReportContent) -> list[str]:
    if not c.references:
        return []
    rows = [
        {
            "policy": name,
            "episodes": str(ref["n_episodes"]),
            "return": f"{ref['mean_return']:.2f} ± {ref['std_return']:.2f}",
            "task progress [%]": f"{100 * ref['mean_task_progress']:.1f} ± {100 * ref['std_task_progress']:.1f}",
            "success [%]": f"{100 * ref['success_rate']:.0f}",
        }
        for name, ref in c.references.items()
    ]
    return [
        "",
        "## Reference policies of the environment (same env kwargs, landscapes of the evaluation episodes)",
        "",
        _table(pd.DataFrame(rows)),
    ]


def _q_gaps(c: ReportContent) -> list[str]:
    if c.q_gaps is None or c.q_gaps.empty:
        return []
    rows = [
        {
            "method": r.label,
            "seeds": str(r.n_seeds),
            "at step": f"{r.timesteps:,}",
            "Q(s0)": f"{r.q_estimate:.2f}",
            "discounted return": f"{r.discounted_return:.2f}",
            "Q - return": f"{r.gap:+.2f}",
            "largest Q - return [at step]": f"{r.max_gap:+.2f} [{r.max_gap_timesteps:,}]",
        }
        for r in c.q_gaps.itertuples()
    ]
    return [
        "",
        "## Q estimate vs return obtained (Fig. 11 analog in numbers)",
        "",
        "On the fixed initial states: the critics' estimate `min_i Q_i(s0, a*)` at the method's own action and the "
        "discounted return its deterministic policy then obtains, means over the complete runs, at the last evaluation "
        "that every one reached, and the largest difference over training (positive: overestimation).",
        "",
        _table(pd.DataFrame(rows)),
    ]


def _every_run(c: ReportContent) -> list[str]:
    if c.run_df.empty:
        return []
    with_final = "final_success_rate" in c.run_df and c.run_df.final_success_rate.notna().any()
    rows = []
    for _, r in c.run_df.sort_values(["method", "seed"]).iterrows():
        row = {
            "method": r.method,
            "seed": str(r.seed),
            "status": r.status,
            "trial": str(r.trial),
            "steps": str(r.timesteps),
            "return": f"{r['return']:.2f}",
            "task progress [%]": f"{100 * r.task_progress:.1f}",
            "success [%]": f"{100 * r.success_rate:.0f}",
            "Q(s0)": f"{r.q_estimate:.2f}",
            "train time [min]": f"{r.train_time_s / 60:.1f}",
        }
        if with_final:
            row["final return"] = _number(r.final_return, ".2f")
            row["final success [%]"] = _number(100 * r.final_success_rate, ".0f")
        rows.append(row)
    return ["", "## Every run", "", _table(pd.DataFrame(rows))]


def _actions(c: ReportContent) -> list[str]:
    if c.actions is None or c.actions.empty:
        return []
    rows = [
        {
            "method": r.method,
            "seed": str(r.seed),
            "at bounds": f"{r.at_bounds:.2f}",
            "std over states": f"{r.action_std_over_states:.3f}",
            "action on landscape 0": f"`{r.first_action}`",
        }
        for _, r in c.actions.sort_values(["method", "seed"]).iterrows()
    ]
    return [
        "",
        "## Actions of the final policies on the first evaluation landscapes",
        "",
        "Fraction of action components at the box bounds (abs(a) > 0.99) and mean std of the actions over the "
        "landscapes: a saturated actor gives 1.0 and 0.0.",
        "",
        _table(pd.DataFrame(rows)),
    ]


def write_markdown(path: str, content: ReportContent) -> None:
    """Write the page.

    :param path: the Markdown file.
    :param content: what it shows.
    """
    lines = [
        *_header(content),
        *_table1(content),
        *_final(content),
        *_seed_level(content),
        *_progress_times(content),
        *_references(content),
        *_q_gaps(content),
        *_every_run(content),
        *_actions(content),
    ]
    if content.notes:
        lines += ["", "## Notes", "", *[f"- {note}" for note in content.notes]]
    if content.figures:
        lines += ["", "## Figures", ""]
        for title, file in content.figures:
            title, _, made_by = title.partition(" | ")
            lines += [f"### {title}", "", f"![{title}]({file})", "", f"Made by `{made_by or content.command}`.", ""]
    text = "\n".join(lines) + "\n"
    if os.path.exists(path):
        # the same page but for its "Generated" time is not rewritten: a report regenerates bit-identically
        with open(path) as page:
            earlier = page.read()
        if _without_time(earlier) == _without_time(text):
            return
    with open(path, "w") as out:
        out.write(text)


def _without_time(page: str) -> str:
    return re.sub(r"^Generated \d{4}-\d\d-\d\d \d\d:\d\d UTC ", "Generated ", page, count=1, flags=re.MULTILINE)
