"""registration: the format, its validation, the git check the sweep relies on, the tuning selection."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_experiments_git import run_git as git

from sb3_qtopt.experiments import dataset, registration, sweep
from sb3_qtopt.experiments.registration import RegistrationError, load_registration
from sb3_qtopt.experiments.trial import RunLayout, RunRecord

EXAMPLE = Path(__file__).resolve().parent / "data" / "example.yml"


def committed_registration(tmp_path: Path, content: dict[str, Any] | None = None) -> Path:
    """The example registration (or ``content``) committed in a new repository; returns its path."""
    repo = tmp_path / "repo"
    (repo / "registrations").mkdir(parents=True)
    git(repo, "init", "-q")
    path = repo / "registrations" / "example.yml"
    if content is None:
        shutil.copy(EXAMPLE, path)
    else:
        path.write_text(yaml.safe_dump(content))
    git(repo, "add", "registrations/example.yml")
    git(repo, "commit", "-q", "-m", "register")
    return path


def registration_with_yaml(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The example registration committed after a copy of the package's ``qtopt.yml`` and ``sac.yml`` (the
    registration's commit is the one that last changed it), with the package reading that copy; its path."""
    from sb3_qtopt import zoo

    path = committed_registration(tmp_path)
    repo = path.parent.parent
    source = Path(zoo.hyperparams_dir())
    (repo / "hyperparams").mkdir()
    for name in ("qtopt.yml", "sac.yml"):
        shutil.copy(source / name, repo / "hyperparams" / name)
    git(repo, "add", "hyperparams")
    path.write_text(path.read_text() + "\n")
    git(repo, "commit", "-q", "-am", "yaml, registered again")
    monkeypatch.setattr(zoo, "hyperparams_dir", lambda: repo / "hyperparams")
    return path


def example(**changes: Any) -> dict[str, Any]:
    data = yaml.safe_load(EXAMPLE.read_text())
    for dotted, value in changes.items():
        target = data
        *parents, last = dotted.split("__")
        for key in parents:
            target = target[key]
        if value is None:
            del target[last]
        else:
            target[last] = value
    return data


def test_trials_of_both_phases_carry_the_commit_and_the_tuned_setting_wins(tmp_path: Path) -> None:
    path = committed_registration(tmp_path)
    reg = load_registration(str(path))
    commit = git(path.parent.parent, "rev-parse", "HEAD")
    tuning = reg.trials("tuning")
    assert len(tuning) == 2 * 2 * 1  # methods x settings x tuning seeds
    assert {spec.registration.commit for spec in tuning if spec.registration} == {commit}
    qtopt = [s for s in tuning if s.method == "qtopt_maxmin_cat"]
    # the setting is applied last: the run settings' algo_hyperparams (0.4) must not override the tuned 0.1
    assert [s.hyperparams["exploration_fraction"] for s in qtopt] == [0.1, 0.4]
    assert [s.setting for s in qtopt] == [0, 1] and {s.seed for s in tuning} == {100}
    assert qtopt[0].run_id == "tuning/Excavation-v0/qtopt_maxmin_cat/setting0/seed100"
    # a tuned registration's evaluation needs the selected settings first
    with pytest.raises(RegistrationError, match="has a tuning phase"):
        reg.trials("evaluation")
    evaluation = reg.trials("evaluation", {"qtopt_maxmin_cat": {"exploration_fraction": 0.1}, "sac": {"learning_rate": 0.001}})
    assert [(s.method, s.seed) for s in evaluation] == [
        ("qtopt_maxmin_cat", 0),
        ("sac", 0),
        ("qtopt_maxmin_cat", 1),
        ("sac", 1),
    ]
    assert evaluation[0].hyperparams["exploration_fraction"] == 0.1 and evaluation[1].hyperparams["learning_rate"] == 0.001
    # policy_kwargs stay plain data, and the YAML entry's critic settings merge with the method's
    yaml_cem = {"samples": 64, "elites": 5, "iterations": 2, "output": "best"}  # hyperparams/qtopt.yml's
    assert evaluation[0].hyperparams["policy_kwargs"] == {"net_arch": [64, 64], "cem": yaml_cem, "action_selection": "maxmin"}
    assert evaluation[0].hyperparams["critic_regularizer_kwargs"]["epsilon"] == 1.0  # from hyperparams/qtopt.yml
    assert evaluation[0].env_kwargs == {"image_size": [36, 44]}


def test_methods_on_some_levels_and_tuning_on_its_own_landscapes(tmp_path: Path) -> None:
    content = example(
        levels=["Excavation-v0", "ExcavationOrder-v0"],
        methods__sac__levels=["Excavation-v0"],
        run__final_n_eval_episodes=5,
        tuning__final_eval_seed=5_000_000,
    )
    reg = load_registration(str(committed_registration(tmp_path, content)))
    evaluation = reg.trials("evaluation", {"qtopt_maxmin_cat": {}, "sac": {}})
    # sac runs on Excavation-v0 only, qtopt on both levels
    assert sorted({(s.method, s.env_id) for s in evaluation}) == [
        ("qtopt_maxmin_cat", "Excavation-v0"),
        ("qtopt_maxmin_cat", "ExcavationOrder-v0"),
        ("sac", "Excavation-v0"),
    ]
    # the evaluation phase keeps the callback's default landscapes, the tuning phase evaluates on its own
    assert {s.evaluation.callback_kwargs().get("final_eval_seed") for s in evaluation} == {None}
    tuning = reg.trials("tuning")
    assert {s.evaluation.callback_kwargs()["final_eval_seed"] for s in tuning} == {5_000_000}
    zoo_callbacks = tuning[0].zoo_config()[tuning[0].env_id]["callback"]
    assert zoo_callbacks[0]["sb3_qtopt.experiments.callbacks.TaskEvalCallback"]["final_eval_seed"] == 5_000_000


def test_an_uncommitted_or_modified_registration_is_refused(tmp_path: Path) -> None:
    path = committed_registration(tmp_path)
    repo = path.parent.parent
    assert registration.committed_file(str(path))[2] == git(repo, "rev-parse", "HEAD")
    path.write_text(path.read_text().replace("seeds: [0, 1]", "seeds: [0, 1, 2]"))
    with pytest.raises(RegistrationError, match="differs from its last commit"):
        load_registration(str(path)).reference()
    git(repo, "add", str(path))  # staged is not committed either
    with pytest.raises(RegistrationError, match="differs from its last commit"):
        registration.committed_file(str(path))
    untracked = repo / "registrations" / "new.yml"
    shutil.copy(EXAMPLE, untracked)
    with pytest.raises(RegistrationError, match="is not committed"):
        registration.committed_file(str(untracked))
    outside = tmp_path / "elsewhere.yml"
    shutil.copy(EXAMPLE, outside)
    with pytest.raises(RegistrationError, match="not in a git repository"):
        registration.committed_file(str(outside))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"seed": [0]}, "unknown key 'seed' \\(did you mean 'seeds'\\?\\)"),
        ({"name": "other"}, "must be the file's name, 'example'"),
        ({"reading_rule": None}, "missing key\\(s\\) \\['reading_rule'\\]"),
        ({"levels": ["Excavation-v9"]}, "'Excavation-v9' is not a registered Gymnasium id"),
        ({"seeds": [0, 0]}, "seeds must be distinct"),
        ({"methods__sac__algo": "ppo"}, "unknown algorithm 'ppo'"),
        ({"methods__sac__hyperparams": {"policy_kwargs": "dict(net_arch=[64])"}}, "must be a mapping \\(plain data\\)"),
        ({"run__n_timestep": 5}, "unknown key 'n_timestep' \\(did you mean 'n_timesteps'\\?\\)"),
        ({"run__eval_freq": 0}, "must be >= 1"),
        ({"metrics": ["final_succes"]}, "unknown metric 'final_succes'"),
        ({"tuning__seeds": [1, 100]}, "disjoint from the evaluation seeds; both have \\[1\\]"),
        ({"tuning__settings__sac": [{"learning_rate": 0.001}]}, "same number of settings"),
        ({"tuning__settings__sac": None}, "same tuning budget; no settings for \\['sac'\\]"),
        ({"methods__sac__levels": ["ExcavationOrder-v0"]}, "not among the registration's levels"),
        (
            {"run__final_n_eval_episodes": 100, "run__final_eval_seed": 5_000_050, "tuning__final_eval_seed": 5_000_000},
            "tuning landscapes 5000000..5000099 overlap the evaluation's 5000050..5000149",
        ),
        ({"tuning__final_eval_seed": -1}, "tuning.final_eval_seed: must be a non-negative integer"),
        (
            {"tuning__selection_rule": {"metric": "last_task_progress", "aggregate": "max"}},
            "choose from \\['mean', 'median'\\]",
        ),
    ],
)
def test_bad_registrations_name_the_key_and_value(tmp_path: Path, changes: dict[str, Any], message: str) -> None:
    path = tmp_path / "example.yml"
    path.write_text(yaml.safe_dump(example(**changes)))
    with pytest.raises(RegistrationError, match=message):
        load_registration(str(path))


def _complete_tuning_run(sweep_dir: Path, spec: Any, last_progress: float) -> None:
    layout = RunLayout(str(sweep_dir), spec.run_id)
    folder = Path(layout.attempt_dir(7)) / spec.algo / f"{spec.env_id}_1"
    folder.mkdir(parents=True)
    (folder / "task_eval.csv").write_text(
        f"timesteps,mean_return,mean_task_progress,success_rate\n150,0.0,0.9,0.0\n300,1.0,{last_progress},0.0\n"
    )
    Path(layout.spec_path).write_text(spec.to_json())
    layout.write_record(RunRecord(spec=spec, trial=7, wall_time_s=1.0, final_return=1.0, machine={"cpu": "x"}))


def test_the_selection_rule_aggregates_by_its_mean_or_median() -> None:
    scores = {0: [1.0, 2.0, 10.0], 1: [3.0, 3.0, 3.0]}  # mean: 4.33 against 3; median: 2 against 3
    assert registration.SelectionRule("m", "mean").select(scores) == 0
    assert registration.SelectionRule("m", "median").select(scores) == 1
    assert registration.SelectionRule("m", "median").aggregate_of(scores[0]) == 2.0


def test_selection_applies_the_registered_rule_to_the_tuning_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = committed_registration(tmp_path)
    reg = load_registration(str(path))
    sweep_dir, results = tmp_path / "tuning", tmp_path / "results" / "example-tuning"
    # the *last* evaluation decides (not the best one: every run had 0.9 at step 150); sac ties -> first setting
    scores: dict[tuple[str, int | None], float] = {
        ("qtopt_maxmin_cat", 0): 0.2,
        ("qtopt_maxmin_cat", 1): 0.5,
        ("sac", 0): 0.3,
        ("sac", 1): 0.3,
    }
    specs = reg.trials("tuning")
    for spec in specs[:-1]:
        _complete_tuning_run(sweep_dir, spec, scores[(spec.method, spec.setting)])
    dataset.export(str(sweep_dir), str(results))
    with pytest.raises(RegistrationError, match="1 tuning run\\(s\\) are not complete"):
        registration.select(reg, str(results))
    # the sweep goes on on another machine: the runs so far live only in the committed dataset
    shutil.rmtree(sweep_dir)
    _complete_tuning_run(sweep_dir, specs[-1], scores[(specs[-1].method, specs[-1].setting)])
    # the sweep folder is not what the selection reads: one line saying what to pass instead
    assert registration.main(["select", str(path), str(sweep_dir)]) == 2
    assert "is a sweep folder: the selection reads its dataset; export it first" in capsys.readouterr().err
    dataset.export(str(sweep_dir), str(results))
    assert registration.main(["select", str(path), str(results)]) == 0
    selection = yaml.safe_load(Path(reg.selection_path).read_text())
    assert selection["registration_commit"] == reg.reference().commit
    assert selection["dataset"] == str(results)
    assert {m: e["setting"] for m, e in selection["selected"].items()} == {"qtopt_maxmin_cat": 1, "sac": 0}
    assert selection["selected"]["qtopt_maxmin_cat"]["scores"] == {0: [0.2], 1: [0.5]}
    assert selection["selected"]["qtopt_maxmin_cat"]["hyperparams"] == {"exploration_fraction": 0.4}
    # the evaluation refuses the selection until it is committed, then uses it
    with pytest.raises(RegistrationError, match="is not committed"):
        registration.load_selection(reg)
    repo = path.parent.parent
    git(repo, "add", "registrations/example.selected.yml")
    git(repo, "commit", "-q", "-m", "select")
    selected, commit = registration.load_selection(reg)
    assert selected == {"qtopt_maxmin_cat": {"exploration_fraction": 0.4}, "sac": {"learning_rate": 0.0003}}
    assert commit == git(repo, "rev-parse", "HEAD")
    _, specs = sweep.registered_trials(str(path), "evaluation")
    assert {s.registration.selection_commit for s in specs if s.registration} == {commit}
    assert [s.hyperparams["learning_rate"] for s in specs if s.method == "sac"] == [0.0003, 0.0003]


def test_check_of_a_tuned_registration_before_its_selection_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`registration check` of the evaluation phase before the selection exists printed a traceback."""
    path = committed_registration(tmp_path)
    assert registration.main(["check", str(path), "--phase", "tuning"]) == 0
    capsys.readouterr()
    assert registration.main(["check", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    [line] = captured.err.splitlines()  # one line, no traceback
    assert line.startswith("python -m sb3_qtopt.experiments.registration: error: ")
    # what is missing, and the command that makes it
    assert f"{path.parent / 'example.selected.yml'} not found" in line
    assert f"`python -m sb3_qtopt.experiments.registration select {path} results/example-tuning`" in line


def test_sweep_refuses_to_enqueue_without_a_committed_registration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(RegistrationError, match="registered trials only"):
        sweep.main(["--sweep-dir", str(tmp_path / "s"), "--n-workers", "0"])
    path = committed_registration(tmp_path)
    path.write_text(path.read_text() + "\n# edited after the commit\n")
    with pytest.raises(RegistrationError, match="differs from its last commit"):
        sweep.main(["--registration", str(path), "--phase", "tuning", "--sweep-dir", str(tmp_path / "s"), "--n-workers", "0"])
    assert not (tmp_path / "s").exists()  # refused before anything was written
    git(path.parent.parent, "checkout", "--", "registrations/example.yml")
    assert (
        sweep.main(["--registration", str(path), "--phase", "tuning", "--sweep-dir", str(tmp_path / "s"), "--n-workers", "0"])
        == 0
    )
    assert "enqueued 4 new trial(s)" in capsys.readouterr().out
    storage = sweep.make_storage(None, str(tmp_path / "s"))
    study = sweep.open_study(storage, "sweep-example-tuning")
    stored = [sweep.spec_from_attrs(t.user_attrs) for t in study.trials]
    assert {s.registration.commit for s in stored if s.registration} == {git(path.parent.parent, "rev-parse", "HEAD")}
    assert json.loads(stored[0].to_json())["hyperparams"]["policy_kwargs"]["net_arch"] == [64, 64]


def test_run_and_dataset_metrics_give_the_last_evaluations_q_gap(tmp_path: Path) -> None:
    reg = load_registration(str(committed_registration(tmp_path)))
    spec = reg.trials("tuning")[0]
    layout = RunLayout(str(tmp_path / "sweep"), spec.run_id)
    folder = Path(layout.attempt_dir(3)) / spec.algo / f"{spec.env_id}_1"
    folder.mkdir(parents=True)
    (folder / "task_eval.csv").write_text(
        "timesteps,mean_return,mean_task_progress,success_rate,q_estimate,q_states_discounted_return\n"
        "150,0.0,0.5,0.0,9.0,1.0\n300,1.0,0.6,0.1,7.5,5.25\n"
    )
    (folder / "task_eval_final.csv").write_text("timesteps,mean_return,mean_task_progress,success_rate\n300,2.0,0.7,0.2\n")
    Path(layout.spec_path).write_text(spec.to_json())
    layout.write_record(RunRecord(spec=spec, trial=3, wall_time_s=1.0, final_return=1.0, machine={"cpu": "x"}))
    metrics = registration.run_metrics(layout)
    # the last row, estimate minus return (not the first row's 8.0, not the other sign)
    assert metrics["last_q_gap"] == pytest.approx(2.25)
    assert metrics["last_task_progress"] == pytest.approx(0.6)
    assert metrics["final_task_progress"] == pytest.approx(0.7)
    # the selection reads the dataset: its metrics of the run are those read from the run's own folder
    dataset.export(str(tmp_path / "sweep"), str(tmp_path / "data"))
    assert registration.dataset_metrics(str(tmp_path / "data")) == {spec.run_id: metrics}


def test_trials_refuse_yaml_entries_changed_since_the_registration(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A method inherits the RL Zoo YAML entry of its level: an edit of it after registering is refused."""
    path = registration_with_yaml(tmp_path, monkeypatch)
    repo = path.parent.parent
    reg = load_registration(str(path))
    reg.check_yaml_unchanged()
    sac = repo / "hyperparams" / "sac.yml"
    text = sac.read_text()
    # an entry no trial uses may change
    sac.write_text(text + "\nSomeOtherEnv-v0:\n  policy: MlpPolicy\n")
    reg.check_yaml_unchanged()
    # the level's entry may not
    sac.write_text(text.replace("learning_rate: !!float 3e-4", "learning_rate: !!float 1e-3", 1))
    with pytest.raises(RegistrationError, match=r"sac\.yml's entry for Excavation-v0 differs"):
        reg.check_yaml_unchanged()
