"""Export finished RL Zoo runs into the Zoo's ``rl-trained-agents`` layout, so that agents can be watched
without training (#26)::

    python -m sb3_qtopt.trained_agents logs/qtopt/Excavation-v0_1 [more run folders] -o rl-trained-agents
    python -m rl_zoo3.enjoy --algo qtopt --env Excavation-v0 -f rl-trained-agents/

A run folder is what ``python -m rl_zoo3.train -f LOGS`` writes, ``LOGS/<algo>/<env>_<n>``. Its final model
``<env>.zip`` becomes ``<folder>/<algo>/<env>_1/<env>.zip`` next to a copy of the Zoo's ``<env>/``
folder (``config.yml``, ``args.yml``, ``vecnormalize.pkl`` if any), which is all that ``enjoy`` and
``record_video`` read (:func:`rl_zoo3.utils.get_model_path`), and a ``record.json``
(:class:`AgentRecord`: the commands that produced the run and its final evaluation). ``<folder>/README.md``
lists every exported agent.

The exported zip is the model minus what watching does not use (:func:`slim_model`), read and written with
SB3's own :func:`~stable_baselines3.common.save_util.load_from_zip_file` and
:func:`~stable_baselines3.common.save_util.save_to_zip_file`:

- the optimizers' state (Adam's moments, twice the critic's size) is emptied; SB3's ``load`` still
  needs one entry per optimizer (``set_parameters(exact_match=True)``), and an empty state is valid;
- each target network (``critic_target``, ``actor_target``) is stored as the same tensors as its online
  network, so ``torch.save`` writes the weights once; acting never reads a target network, and a training
  run resumed from the file starts with target = online, as at initialisation;
- the saved ``buffer_size`` is 1: ``rl_zoo3.enjoy`` and ``record_video`` shrink the replay buffer on load
  only for their own fixed list of off-policy algorithms (``off_policy_algos``), which has no ``qtopt``.
  Without this, loading the paper's Excavation-v0 model reserves its whole 250k-transition buffer
  (2.73 GB of address space). To train the exported agent further, pass
  ``QtOpt.load(path, buffer_size=N)``. The run's own ``config.yml`` keeps the buffer size it trained with.

- for TD3 and SAC, whose acting reads only the actor, the critics are stored in float16
  (:data:`UNREAD_BY_ACTING`; ``--full-precision`` keeps them in float32): the actions are exactly those of
  the run, the file is a third smaller, and SB3's ``load`` copies them back into its float32 parameters
  (rounded to float16's 11 significant bits, which matters to what reads the critics: a run trained further
  from the file, or :mod:`sb3_qtopt.experiments.qmap`'s Q maps). Tensors that the actor shares with a critic
  (``share_features_extractor=True``) stay in float32.
  QtOpt acts by a CEM search on its critics, so its weights stay as trained.

The agents of a registered comparison are chosen by a stated rule, not by hand (:func:`choose_runs`)::

    python -m sb3_qtopt.trained_agents --comparison results/when_qtopt --registration registrations/when_qtopt.yml

The chosen runs' folders hold their models; a dataset keeps only their evaluations. Where a folder is not on
this machine (a comparison whose sessions ran on several machines), ``--reproduce`` reruns the run on the
dataset's code commit and CPU type, and exports the rerun only if every evaluation episode it wrote equals the
dataset's (:mod:`sb3_qtopt.experiments.reproduce`; each such ``record.json`` says so in ``reproduced``).

Hand-rolled because neither SB3 nor the Zoo has an export step: the Zoo's agents are uploaded whole
(``rl_zoo3.push_to_hub``), replay-buffer size and optimizer state included.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import shlex
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from sb3_qtopt.experiments.comparison import Comparison

#: Files of the run folder's ``<env>/`` sub-folder that enjoy / record_video read.
ZOO_FILES = ("config.yml", "args.yml", "vecnormalize.pkl")
#: The TaskEvalCallback summaries, the final evaluation on unseen landscapes first.
EVAL_TABLES = ("task_eval_final.csv", "task_eval.csv")
RECORD = "record.json"
#: Columns of a TaskEvalCallback summary that the record keeps.
FIGURES = ("timesteps", "n_episodes", "mean_return", "std_return", "mean_task_progress", "success_rate")
#: Prefixes of the ``policy`` parameters that acting does not read, by algorithm (SB3's TD3 and SAC act with
#: ``policy.actor`` alone): the export stores them in float16 (see the module docstring).
UNREAD_BY_ACTING: dict[str, tuple[str, ...]] = {"sac": ("critic.", "critic_target."), "td3": ("critic.", "critic_target.")}
#: The algorithms whose agents a comparison's export ships (:func:`choose_runs`): QtOpt in the configuration the
#: registered rule selects, and SAC, the comparison's baseline with the same critics.
COMPARISON_ALGOS = ("qtopt", "sac")


@dataclasses.dataclass(frozen=True)
class AgentRecord:
    """What an exported agent is and how it came about (``record.json`` next to its zip)."""

    algo: str
    env_id: str
    #: the run folder it was exported from
    source: str
    #: the command lines that produced the run: the run's ``command.txt`` (written by the sweep) and any given
    commands: tuple[str, ...]
    #: the training steps of the model
    num_timesteps: int
    #: the run's last evaluation: ``task_eval_final.csv`` (final evaluation) if present, else the last row of
    #: ``task_eval.csv``; None if the run has neither
    evaluation_file: str | None
    evaluation: dict[str, float] | None
    source_bytes: int
    exported_bytes: int
    #: the comparison method, seed and the rule that chose the run (:func:`choose_runs`); None when exported by hand
    method: str | None = None
    seed: int | None = None
    choice: str | None = None
    #: prefixes of the parameters stored in float16 (:data:`UNREAD_BY_ACTING`)
    float16: tuple[str, ...] = ()
    #: for a run whose folder was not on this machine: how its rerun reproduced it
    #: (:meth:`sb3_qtopt.experiments.reproduce.Reproduction.describe`); None for the run's own folder
    reproduced: str | None = None

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> AgentRecord:
        fields = json.loads(text)
        fields["commands"] = tuple(fields["commands"])
        fields["float16"] = tuple(fields.get("float16", ()))
        return cls(**fields)


@dataclasses.dataclass(frozen=True)
class Choice:
    """A run of a registered comparison chosen for export (:func:`choose_runs`)."""

    algo: str
    method: str
    level: str
    seed: int
    #: the Zoo run folder (the dataset's ``folder`` column)
    folder: str
    #: the run's key in the dataset (``runs.csv``'s ``run_id``)
    run_id: str
    #: its final task progress on the registered evaluation landscapes [%]
    final_task_progress: float
    #: the rule, in words, with the numbers it compared
    reason: str


def choose_runs(comparison: Comparison, run_table: pd.DataFrame, algos: Sequence[str] = COMPARISON_ALGOS) -> list[Choice]:
    """The comparison's runs to ship as trained agents: for each algorithm and level, the *median run*.

    - The method: for ``qtopt`` the configuration the registered rule selects as QtOpt's default
      (``comparison.default``, from H3); for ``sac`` and ``td3`` the comparison's arm of that algorithm with
      the paper's critics (``sac``, ``td3``; not ``sac_shared_cnn``).
    - The run: the method's complete runs on the level (runs that failed because of the method have no
      model) ordered by final task progress, then by seed; the one at position ``(n - 1) // 2`` (the median,
      the lower of the two middle runs for an even count). A typical run of the method, not its best: what
      one training run of it gives. The reason names the number of runs, so a cell with fewer than the
      registered seeds says so.

    :param comparison: :func:`sb3_qtopt.experiments.comparison.analyse`'s result.
    :param run_table: the dataset's ``runs.csv`` (:attr:`sb3_qtopt.experiments.dataset.Dataset.run_table`),
        for the run folders.
    :raises ValueError: QtOpt's default is not decided yet, an algorithm has no arm in the comparison, a level
        of the method has no complete run, or a chosen run has no single complete evaluation-phase row of the
        registration in ``run_table``.
    """
    import json

    from sb3_qtopt.experiments.comparison import SAC, TD3

    phase = run_table.spec.map(lambda spec: json.loads(spec).get("phase", "evaluation") if spec else "evaluation")
    runs = run_table[(run_table.registration == comparison.registration.name) & (phase == "evaluation")]

    arms = {"sac": SAC, "td3": TD3}
    choices = []
    for algo in algos:
        if algo == "qtopt":
            method = comparison.default["method"]
            if method is None:
                raise ValueError(f"QtOpt's default configuration is not decided yet (H3: {comparison.default['because']})")
            why = f"QtOpt's default configuration, {comparison.label(method)} (H3: {comparison.default['because']})"
        elif algo in arms:
            method, why = arms[algo], f"the comparison's {comparison.label(arms[algo])}"
        else:
            raise ValueError(f"no comparison arm for algo {algo!r}; choose from {['qtopt', *arms]}")
        for level in comparison.levels_of(method):
            scores = comparison.scores
            cell = scores[(scores.method == method) & (scores.level == level) & ~scores.failed.astype(bool)]
            cell = cell.dropna(subset=["final_task_progress"])
            if cell.empty:
                raise ValueError(f"{method} has no complete run on {level}: no agent to export there")
            ordered = cell.sort_values(["final_task_progress", "seed"], kind="stable")
            median = ordered.iloc[(len(ordered) - 1) // 2]
            seed = int(median.seed)
            rows = runs[
                (runs.method == method) & (runs.env_id == level) & (runs.seed.astype(str) == str(seed))
                & (runs.status == "complete")
            ]  # fmt: skip
            if len(rows) != 1:
                raise ValueError(
                    f"{method} seed {seed} on {level}: {len(rows)} complete evaluation rows of "
                    f"{comparison.registration.name} in runs.csv, expected 1"
                )
            progress = ", ".join(f"seed {int(r.seed)}: {r.final_task_progress:.1f}" for r in cell.itertuples())
            choices.append(
                Choice(
                    algo=algo,
                    method=method,
                    level=level,
                    seed=seed,
                    folder=str(rows.iloc[0].folder),
                    run_id=str(rows.iloc[0].run_id),
                    final_task_progress=float(median.final_task_progress),
                    reason=f"{why}; the median of its {len(cell)} runs by final task progress [%] ({progress})",
                )
            )
    return choices


def export_comparison(
    dataset_folder: str,
    registration_path: str,
    folder: Path | str,
    algos: Sequence[str] = COMPARISON_ALGOS,
    reps: int | None = None,
    force: bool = False,
    full_precision: bool = False,
    method_failures: Sequence[str] = (),
    allow_mixed: bool = False,
    tuning_dataset: str | None = None,
    command: str = "",
    stopped: bool = False,
    reproduce_dir: str | None = None,
    n_workers: int = 2,
) -> list[AgentRecord]:
    """Export the agents :func:`choose_runs` chooses from a comparison's evaluation dataset (its run folders must
    be on this machine). The rule is applied as the report applies it
    (:func:`~sb3_qtopt.experiments.comparison.analyse`): give the report's ``--method-failure`` runs and
    ``--allow-mixed`` here too, or QtOpt's default may differ from the report's.

    :param reps: bootstrap resamples of the rule (None: the registered number).
    :param tuning_dataset: the tuning phase's dataset whose code commit and selection the runs must have
        (default ``results/<name>-tuning``, as the report).
    :param command: the command line to record in each agent's record.
    :param stopped: as the report's ``--stopped``: without it, an interim reading (k < 5 seeds) is refused.
    :param reproduce_dir: a sweep folder in which to rerun the chosen runs whose folders are not on this
        machine (:func:`sb3_qtopt.experiments.reproduce.reproduce`, with ``n_workers``); each is exported from
        its rerun once that reproduces the run's evaluations exactly. None: such runs are refused.
    :raises ValueError: an interim reading, what :func:`choose_runs` refuses, or a rerun that does not
        reproduce its run.
    :raises FileNotFoundError: a chosen run's folder is not here, and no ``reproduce_dir``.
    """
    import warnings

    from sb3_qtopt.experiments import comparison, dataset
    from sb3_qtopt.experiments.registration import load_registration

    registration = load_registration(registration_path)
    data = dataset.load(dataset_folder)
    commits, tuning = comparison.rule_inputs(registration, tuning_dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        result = comparison.analyse(
            data, registration, comparison.REPS if reps is None else reps, allow_mixed, commits, method_failures,
            stopped=stopped, tuning=tuning,
        )  # fmt: skip
    if result.interim:  # the agents follow the comparison's result, as the README does
        raise ValueError(
            f"an interim reading (k = {len(result.seeds_read)} of {len(registration.seeds)} seeds complete for every "
            "method and level): export once the sweep is complete, or pass --stopped once the compute is spent"
        )
    choices = choose_runs(result, data.run_table, algos)
    absent = [choice for choice in choices if not Path(choice.folder).is_dir()]
    reproduced: dict[str, Any] = {}
    if absent and reproduce_dir is None:  # before any export, so that nothing is half done
        first = absent[0]
        table = data.run_table
        hours = sum(float(t) for t in table[table.run_id.isin([c.run_id for c in absent])].wall_time_s) / 3600
        raise FileNotFoundError(
            f"{len(absent)} chosen run folder(s) are not on this machine, e.g. {first.method} seed {first.seed} on "
            f"{first.level}: {first.folder} (runs.csv). Run this from the repository root of the machine whose sweep "
            f"wrote them, or add --reproduce to rerun them here and export the reruns that reproduce them exactly "
            f"(on the runs' CPU type; their finishing attempts took {hours:.2f} h of wall-clock time)"
        )
    if absent:
        from sb3_qtopt.experiments.reproduce import reproduce

        assert reproduce_dir is not None
        for reproduction in reproduce(data, [choice.run_id for choice in absent], reproduce_dir, n_workers):
            reproduced[reproduction.run_id] = reproduction
    command = command or f"python -m sb3_qtopt.trained_agents --comparison {dataset_folder} --registration {registration_path}"
    records = []
    for choice in choices:
        rerun = reproduced.get(choice.run_id)
        source = rerun.folder if rerun else choice.folder
        description = rerun.describe() if rerun else None
        records.append(export_agent(source, folder, [command], force, full_precision, choice, description))
    return records


def _is_optimizer_state(state: Any) -> bool:
    return isinstance(state, dict) and set(state) == {"state", "param_groups"}


def slim_model(source: Path, target: Path, float16: Sequence[str] = ()) -> int:
    """Write ``source`` (an SB3 zip) to ``target`` without what acting does not use (see the module
    docstring); returns the model's ``num_timesteps``.

    :param float16: prefixes of ``policy`` parameters to store in float16 (those acting does not read).
    """
    import torch as th
    from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file

    data, loaded, pytorch_variables = load_from_zip_file(source, device="cpu")
    params: dict[str, dict[str, Any]] = dict(loaded)  # type: ignore[arg-type]  # typed Tensor, holds state dicts
    if data is None:
        raise ValueError(f"{source} has no SB3 data (is it an SB3 model zip?)")
    slim: dict[str, Any] = {}
    for name, state in params.items():
        if _is_optimizer_state(state):
            slim[name] = {"state": {}, "param_groups": state["param_groups"]}
            continue
        state = dict(state)
        if name == "policy" and float16:
            # a tensor that acting reads may also sit under a prefix (SB3's share_features_extractor=True puts
            # the actor's CNN into the critic): only tensors whose storage no other key holds are cast
            read = {t.untyped_storage().data_ptr() for k, t in state.items() if not k.startswith(tuple(float16))}
            for key, tensor in state.items():
                unread = key.startswith(tuple(float16)) and tensor.untyped_storage().data_ptr() not in read
                if unread and tensor.is_floating_point():
                    state[key] = tensor.to(th.float16)
        for key in list(state):
            head, _, rest = key.partition(".")
            online = f"{head.removesuffix('_target')}.{rest}"
            if head.endswith("_target") and online in state and state[online].shape == state[key].shape:
                state[key] = state[online]  # shared storage: torch.save writes it once
        slim[name] = state
    if "buffer_size" in data:
        data["buffer_size"] = 1
    target.parent.mkdir(parents=True, exist_ok=True)
    save_to_zip_file(target, data=data, params=slim, pytorch_variables=pytorch_variables)
    return int(data.get("num_timesteps", 0))


def _last_evaluation(run_dir: Path) -> tuple[str | None, dict[str, float] | None]:
    for name in EVAL_TABLES:
        path = run_dir / name
        if path.is_file():
            with path.open() as file:
                rows = list(csv.DictReader(file))
            if rows:
                return name, {key: float(rows[-1][key]) for key in FIGURES if key in rows[-1]}
    return None, None


def _run_parts(run_dir: Path) -> tuple[str, str]:
    """``(algo, env_id)`` of a Zoo run folder ``<log folder>/<algo>/<env>_<n>``."""
    env_id, sep, number = run_dir.name.rpartition("_")
    if not sep or not number.isdigit():
        raise ValueError(f"{run_dir} is not a Zoo run folder <log folder>/<algo>/<env id>_<n>")
    return run_dir.parent.name, env_id


def export_agent(
    run_dir: Path | str,
    folder: Path | str,
    commands: Sequence[str] = (),
    force: bool = False,
    full_precision: bool = False,
    choice: Choice | None = None,
    reproduced: str | None = None,
    reason: str | None = None,
) -> AgentRecord:
    """Export the final model of the Zoo run ``run_dir`` to ``folder/<algo>/<env>_1/`` (see the module docstring).

    :param run_dir: ``<log folder>/<algo>/<env>_<n>``, with ``<env>.zip`` and the Zoo's ``<env>/config.yml``.
    :param folder: the trained-agents folder (the Zoo's ``-f`` for enjoy / record_video).
    :param commands: command lines to record besides the run's own ``<env>/command.txt``.
    :param force: replace an agent already exported for the same algorithm and env.
    :param full_precision: keep the parameters acting does not read in float32 (default: float16).
    :param choice: why this run was chosen (:func:`choose_runs`), recorded.
    :param reproduced: ``run_dir`` is a rerun of the chosen run: how it reproduced it, recorded.
    :param reason: without ``choice``: why this run was exported, in words (``--reason``), recorded as its choice.
    :return: the record, also written to ``record.json`` next to the zip.
    """
    run_dir, folder = Path(run_dir), Path(folder)
    if choice is not None and reason is not None:
        raise ValueError("give a choice or a reason, not both: a chosen run's reason is the rule's")
    algo, env_id = _run_parts(run_dir)
    model, zoo_dir = run_dir / f"{env_id}.zip", run_dir / env_id
    if not model.is_file() or not (zoo_dir / "config.yml").is_file():
        raise FileNotFoundError(f"{run_dir} has no final model {model.name} or no {env_id}/config.yml: is the run finished?")
    target = folder / algo / f"{env_id}_1"
    if target.exists():
        if not force:
            raise FileExistsError(f"{target} exists; pass force=True (--force) to replace it")
        shutil.rmtree(target)
    float16 = () if full_precision else UNREAD_BY_ACTING.get(algo, ())
    num_timesteps = slim_model(model, target / f"{env_id}.zip", float16)
    (target / env_id).mkdir()
    for name in ZOO_FILES:
        if (zoo_dir / name).is_file():
            shutil.copy2(zoo_dir / name, target / env_id / name)
    own = (zoo_dir / "command.txt").read_text().strip() if (zoo_dir / "command.txt").is_file() else None
    evaluation_file, evaluation = _last_evaluation(run_dir)
    method, seed = (choice.method, choice.seed) if choice else _sweep_method_and_seed(run_dir)
    record = AgentRecord(
        algo=algo,
        env_id=env_id,
        source=str(run_dir),
        commands=(*([own] if own else []), *commands),
        num_timesteps=num_timesteps,
        evaluation_file=evaluation_file,
        evaluation=evaluation,
        source_bytes=model.stat().st_size,
        exported_bytes=(target / f"{env_id}.zip").stat().st_size,
        method=method,
        seed=seed,
        choice=choice.reason if choice else reason,
        float16=tuple(float16),
        reproduced=reproduced,
    )
    (target / RECORD).write_text(record.to_json())
    write_index(folder)
    return record


def _sweep_method_and_seed(run_dir: Path) -> tuple[str | None, int | None]:
    """A sweep run's method and seed, from the ``run.json`` of its run folder
    (``<sweep>/runs/<run_id>/trial<N>/<algo>/<env>_1``, :class:`~sb3_qtopt.experiments.trial.RunLayout`);
    ``(None, None)`` for a run the sweep did not make."""
    from sb3_qtopt.experiments.trial import RunRecord

    path = run_dir.parents[2] / "run.json" if len(run_dir.parents) > 2 else None
    if path is None or not path.is_file() or not run_dir.parent.parent.name.startswith("trial"):
        return None, None
    spec = RunRecord.from_json(path.read_text()).spec
    return spec.method, spec.seed


def write_index(folder: Path | str) -> Path:
    """Write ``folder/README.md``: one row per exported agent (its ``record.json``), and how to watch it."""
    folder = Path(folder)
    records = [AgentRecord.from_json(path.read_text()) for path in sorted(folder.glob(f"*/*_1/{RECORD}"))]
    lines = [
        "# Trained agents",
        "",
        "Written by `python -m sb3_qtopt.trained_agents RUN_DIR ... -o FOLDER`; watch an agent with",
        f"`python -m rl_zoo3.enjoy --algo ALGO --env ENV -f {folder.name}/` (the `render` extra) or record it with",
        f"`python -m rl_zoo3.record_video --algo ALGO --env ENV -f {folder.name}/ -n 200` (the `video` extra).",
        "Each agent's `record.json` holds the commands that trained it.",
        "",
        "| algo | method | seed | env | steps | evaluation | episodes | return | task progress | success | size |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    total = 0
    for record in records:
        total += record.exported_bytes
        figures = record.evaluation or {}
        lines.append(
            f"| {record.algo} | {record.method or '-'} | {'-' if record.seed is None else record.seed} | "
            f"{record.env_id} | {record.num_timesteps:,} | {record.evaluation_file or '-'} | "
            f"{figures.get('n_episodes', float('nan')):.0f} | {figures.get('mean_return', float('nan')):.2f} | "
            f"{100 * figures.get('mean_task_progress', float('nan')):.1f} % | "
            f"{100 * figures.get('success_rate', float('nan')):.0f} % | {record.exported_bytes / 1e6:.2f} MB |"
        )
    lines += ["", f"{len(records)} agents, {total / 1e6:.2f} MB in all."]
    chosen = [record for record in records if record.choice]
    if chosen:
        lines += ["", "Why each run was chosen (by `--comparison`'s rule, or as `--reason` says):", ""]
        lines += [f"- {record.algo} on {record.env_id}: {record.choice}." for record in chosen]
    reruns = [record for record in records if record.reproduced]
    if reruns:
        lines += ["", "Exported from a rerun, the run's own folder not being on the exporting machine "
                  "(`--reproduce`, `sb3_qtopt.experiments.reproduce`):", ""]  # fmt: skip
        lines += [f"- {record.algo} on {record.env_id}: {record.reproduced}." for record in reruns]
    halved = sorted({prefix for record in records for prefix in record.float16})
    if halved:
        lines += ["", f"Parameters that acting does not read ({', '.join(f'`{p}`' for p in halved)}) are stored in float16."]
    lines.append("")
    path = folder / "README.md"
    path.write_text("\n".join(lines))
    return path


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", type=Path, help="Zoo run folders <log folder>/<algo>/<env>_<n>")
    parser.add_argument("-o", "--folder", type=Path, default=Path("rl-trained-agents"), help="default: rl-trained-agents")
    parser.add_argument("--command", action="append", default=[], help="a command line to record (repeatable)")
    parser.add_argument("--force", action="store_true", help="replace agents already exported")
    parser.add_argument("--reason", help="with run folders: why these runs are exported, recorded (and listed in the index)")
    parser.add_argument("--full-precision", action="store_true", help="keep the parameters acting does not read in float32")
    parser.add_argument(
        "--comparison", metavar="DATASET", help="instead of RUNS: the runs choose_runs picks from this evaluation "
        "dataset (results/<name>) of a registered comparison",
    )  # fmt: skip
    parser.add_argument("--registration", help="with --comparison: the comparison's registration (registrations/<name>.yml)")
    parser.add_argument(
        "--algo", action="append", choices=("qtopt", "sac", "td3"), help=f"with --comparison (default {COMPARISON_ALGOS})"
    )
    parser.add_argument(
        "--reproduce", nargs="?", const="", default=None, metavar="SWEEP_DIR",
        help="with --comparison: rerun the chosen runs whose folders are not on this machine (in SWEEP_DIR, default "
        "logs/sweeps/<name>-agents; resumable) and export each rerun that reproduces its run exactly",
    )  # fmt: skip
    parser.add_argument("--n-workers", type=int, default=2, help="with --reproduce: parallel reruns (default 2)")
    # the rule's options, as the report takes them (with --comparison)
    from sb3_qtopt.experiments.comparison import add_rule_options

    add_rule_options(parser)
    args = parser.parse_args(argv)
    if bool(args.runs) == bool(args.comparison):
        parser.error("give either run folders or --comparison DATASET (with --registration)")
    if args.comparison and not args.registration:
        parser.error("--comparison needs --registration")
    if args.reason is not None and args.comparison:
        parser.error("--reason is for run folders; --comparison records the rule's reasons")
    if args.reproduce is not None and not args.comparison:
        parser.error("--reproduce needs --comparison")
    if args.n_workers < 1:
        parser.error(f"--n-workers must be >= 1, got {args.n_workers}")
    if args.comparison:
        command = "python -m sb3_qtopt.trained_agents " + shlex.join(sys.argv[1:] if argv is None else argv)
        reproduce_dir = args.reproduce
        if reproduce_dir == "":
            reproduce_dir = str(Path("logs") / "sweeps" / f"{Path(args.registration).stem}-agents")
        records = export_comparison(
            args.comparison, args.registration, args.folder, args.algo or COMPARISON_ALGOS, args.bootstrap_reps,
            args.force, args.full_precision, args.method_failure, args.allow_mixed, args.tuning_dataset, command,
            args.stopped, reproduce_dir, args.n_workers,
        )  # fmt: skip
    else:
        records = [
            export_agent(run, args.folder, args.command, args.force, args.full_precision, reason=args.reason)
            for run in args.runs
        ]
    for record in records:
        run = record.source
        print(
            f"{run} -> {args.folder / record.algo / (record.env_id + '_1')}: "
            f"{record.source_bytes / 1e6:.2f} MB -> {record.exported_bytes / 1e6:.2f} MB"
        )
    print(f"Index: {args.folder / 'README.md'}")


if __name__ == "__main__":
    main()
