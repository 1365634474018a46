"""sb3_qtopt.trained_agents: a tiny Zoo run exported to the rl-trained-agents layout, then watched with enjoy."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml
from PIL import Image
from test_experiments_comparison import (  # tests/ is on sys.path
    LEVELS,
    SELECTED,
    committed_selection,
    tuned_registration,
    write_dataset,
    write_registration,
)
from test_experiments_comparison import analyse as analyse_synthetic

from sb3_qtopt import QtOpt
from sb3_qtopt.experiments import dataset
from sb3_qtopt.trained_agents import AgentRecord, choose_runs, export_agent, export_comparison, main

pytestmark = pytest.mark.zoo

ENV = "Excavation-v0"
EVAL = "callback:[{'sb3_qtopt.experiments.callbacks.TaskEvalCallback': dict(eval_freq=150, n_eval_episodes=2, n_q_states=0)}]"


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}
    result = subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 300-step QtOpt run through the Zoo (200 gradient steps, so the target network lags the online one)."""
    cwd = tmp_path_factory.mktemp("agents")
    run(
        *("rl_zoo3.train", "--algo", "qtopt", "--env", ENV, "-n", "300", "--seed", "1", "-f", "logs", "--num-threads", "1"),
        *("--eval-freq", "-1", "--env-kwargs", "image_size:(36, 44)", "-params", "learning_starts:100", "batch_size:16"),
        *("buffer_size:300", "cem_samples:16", "cem_elites:4", EVAL),
        cwd=cwd,
    )
    return cwd / "logs" / "qtopt" / f"{ENV}_1"


@pytest.fixture(scope="module")
def exported(run_dir: Path) -> tuple[Path, AgentRecord]:
    folder = run_dir.parents[2] / "rl-trained-agents"
    return folder, export_agent(run_dir, folder, commands=["python -m sb3_qtopt.trained_agents ..."])


def test_layout_record_and_index(run_dir: Path, exported: tuple[Path, AgentRecord]) -> None:
    folder, record = exported
    agent = folder / "qtopt" / f"{ENV}_1"
    assert {p.relative_to(agent).as_posix() for p in agent.rglob("*") if p.is_file()} == {
        f"{ENV}.zip",
        f"{ENV}/config.yml",
        f"{ENV}/args.yml",
        "record.json",
    }
    assert AgentRecord.from_json((agent / "record.json").read_text()) == record
    # the Zoo's own command.txt of the run comes first, then the commands given
    assert "rl_zoo3.train --algo qtopt" in record.commands[0] and record.commands[1].startswith("python -m sb3_qtopt")
    assert record.num_timesteps == 300 and record.evaluation_file == "task_eval.csv"
    assert record.evaluation is not None and record.evaluation["timesteps"] == 300 and record.evaluation["n_episodes"] == 2
    # the optimizer's moments and the separate target weights are gone: well under half the size
    assert record.exported_bytes < 0.4 * record.source_bytes
    assert f"| qtopt | - | - | {ENV} | 300 |" in (folder / "README.md").read_text()  # no method, seed: by hand
    with pytest.raises(FileExistsError, match="force"):
        export_agent(run_dir, folder)


def test_exported_model_acts_like_the_run_and_loads_with_a_one_slot_buffer(
    run_dir: Path, exported: tuple[Path, AgentRecord]
) -> None:
    folder, _ = exported
    th.manual_seed(0)
    source = QtOpt.load(run_dir / f"{ENV}.zip", device="cpu")
    agent = QtOpt.load(folder / "qtopt" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    assert source.buffer_size == 300 and agent.buffer_size == 1
    assert source.replay_buffer is None and agent.replay_buffer is None  # allocated at a first learn() only
    online, target = agent.policy.critic.state_dict(), agent.policy.critic_target.state_dict()
    assert all(th.equal(online[key], target[key]) for key in online)
    # the source's target network lags its online one, and the export kept the online one
    source_online, source_target = source.policy.critic.state_dict(), source.policy.critic_target.state_dict()
    assert not all(th.equal(source_online[key], source_target[key]) for key in source_online)
    assert all(th.equal(source_online[key], online[key]) for key in online)
    with zipfile.ZipFile(folder / "qtopt" / f"{ENV}_1" / f"{ENV}.zip") as archive:
        assert th.load(archive.open("critic.optimizer.pth"), weights_only=True)["state"] == {}
    env = gym.make(ENV, image_size=(36, 44))
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        th.manual_seed(seed)
        expected, _ = source.predict(obs, deterministic=True)
        th.manual_seed(seed)
        actual, _ = agent.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actual, expected)


def test_enjoy_and_the_command_line_find_the_exported_agent(run_dir: Path, exported: tuple[Path, AgentRecord]) -> None:
    folder, _ = exported
    cwd = folder.parent
    result = run("rl_zoo3.enjoy", "--algo", "qtopt", "--env", ENV, "-f", f"{folder.name}/", "--no-render", "-n", "50", cwd=cwd)
    assert f"Loading {folder.name}/qtopt/{ENV}_1/{ENV}.zip" in result.stdout
    assert re.search(r"Mean reward: \d+\.\d+", result.stdout)
    main([str(run_dir), "-o", str(cwd / "again"), "--command", "cmd one", "--reason", "an interim agent"])
    record = json.loads((cwd / "again" / "qtopt" / f"{ENV}_1" / "record.json").read_text())
    assert record["commands"][-1] == "cmd one" and record["choice"] == "an interim agent"
    assert f"- qtopt on {ENV}: an interim agent." in (cwd / "again" / "README.md").read_text()
    with pytest.raises(SystemExit):
        main(["--comparison", "results/x", "--registration", "r.yml", "--reason", "mine"])  # the rule gives the reasons


def test_a_sweep_run_s_method_and_seed_are_recorded_from_its_run_record(run_dir: Path, tmp_path: Path) -> None:
    from sb3_qtopt.experiments.trial import RegistrationRef, RunLayout, RunRecord, spec_from_protocol

    ref = RegistrationRef("test", "registrations/test.yml", "0" * 40)
    spec = spec_from_protocol("qtopt_maxmin_cat", 7, "smoke", read_yaml=False, registration=ref)
    layout = RunLayout(str(tmp_path / "sweep"), spec.run_id)
    sweep_run = Path(layout.attempt_dir(3)) / "qtopt" / f"{ENV}_1"  # as the sweep lays a run out
    shutil.copytree(run_dir, sweep_run)
    layout.write_record(RunRecord(spec=spec, trial=3, wall_time_s=1.0, final_return=0.0, machine={}))
    record = export_agent(sweep_run, tmp_path / "agents", reason="a test")
    assert (record.method, record.seed, record.choice) == ("qtopt_maxmin_cat", 7, "a test")
    assert f"| qtopt | qtopt_maxmin_cat | 7 | {ENV} |" in (tmp_path / "agents" / "README.md").read_text()


def test_a_folder_that_is_not_a_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a Zoo run folder"):
        export_agent(tmp_path / "logs" / "qtopt" / "Excavation-v0", tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="is the run finished"):
        export_agent(tmp_path / "logs" / "qtopt" / f"{ENV}_1", tmp_path / "out")


def test_a_gif_of_the_exported_agent_on_its_own_image_size(exported: tuple[Path, AgentRecord], tmp_path: Path) -> None:
    from sb3_qtopt import animation

    folder, _ = exported
    model, env_kwargs = animation.trained_agent("qtopt", folder=folder)
    assert env_kwargs == {"image_size": (36, 44)}  # from the run's args.yml: the 65x84 default would not fit the CNN
    assert model.buffer_size == 1 and model.replay_buffer is None
    assert animation.agent_label(model) == "QtOpt + maxmin + CAT agent"  # the loaded zip's own configuration
    animation.main(["--algo", "qtopt", "-f", str(folder), "-o", str(tmp_path / "agent.gif"), "--seed", "2"])
    with Image.open(tmp_path / "agent.gif") as image:
        assert image.n_frames >= 2
    # a run whose image size came from its hyperparameters (a sweep's generated YAML: config.yml), not from
    # --env-kwargs (args.yml has none): as rl_zoo3.enjoy reads them
    copy = tmp_path / "agents" / "qtopt" / f"{ENV}_1"
    shutil.copytree(folder / "qtopt" / f"{ENV}_1", copy)
    for name, value in (("args.yml", None), ("config.yml", {"image_size": (36, 44)})):
        saved = yaml.unsafe_load((copy / ENV / name).read_text())  # the Zoo's OrderedDicts
        saved["env_kwargs"] = value
        (copy / ENV / name).write_text(yaml.dump(saved))
    assert animation.trained_agent("qtopt", folder=tmp_path / "agents")[1] == {"image_size": (36, 44)}


def test_the_agents_follow_the_tuning_selection_as_the_report_does(tmp_path: Path) -> None:
    path, tuning_folder = tuned_registration(tmp_path)
    commit = committed_selection(path, tuning_folder)
    off = {**SELECTED, "qtopt_maxmin": {"exploration_fraction": 0.1}}  # its selection is 0.4
    data = write_dataset(tmp_path / "d", hyperparams=off, selection_commit=commit)
    with pytest.raises(ValueError, match="20 evaluation run\\(s\\) did not run their method's selected tuning setting"):
        export_comparison(data, path, tmp_path / "agents", reps=50, tuning_dataset=tuning_folder)
    assert not (tmp_path / "agents").exists()


@pytest.fixture
def registration_path(tmp_path: Path) -> str:
    return write_registration(tmp_path)


def zoo_run_folder(model: Any, tmp_path: Path, algo: str) -> Path:
    """``model``, its weights moved off their initial values (so that float16 rounds them, and a target
    network differs from its online one), saved as the final model of a Zoo run folder."""
    with th.no_grad():
        for parameter in model.policy.parameters():
            parameter.add_(0.01 * th.randn_like(parameter))
    run_dir = tmp_path / "logs" / algo / f"{ENV}_1"
    (run_dir / ENV).mkdir(parents=True)
    (run_dir / ENV / "config.yml").write_text("!!python/object/apply:collections.OrderedDict\n- []\n")
    model.save(run_dir / f"{ENV}.zip")
    return run_dir


def test_choose_runs_takes_the_median_run_of_the_rule_s_configuration(tmp_path: Path, registration_path: str) -> None:
    # CAT ahead of maxmin on every level (the synthetic default), so QtOpt's default is QtOpt + maxmin + CAT
    progress = {
        ("qtopt_maxmin_cat", "Excavation-v0"): [62.0, 90.0, 70.0, 55.0, 66.0],  # median 66 (seed 4); best: seed 1
        ("sac", "ExcavationTrench80cm-v0"): [50.0] * 5,  # all tied: seed 2, the middle one in seed order
    }
    folder = write_dataset(tmp_path / "d", progress=progress)
    result = analyse_synthetic(folder, registration_path)
    assert result.default["method"] == "qtopt_maxmin_cat"
    table = dataset.load(folder).run_table
    # a row of the same method, level and seed from the tuning phase is not the comparison's run
    tuning = table[table.run_id == "Excavation-v0/qtopt_maxmin_cat/seed4"].assign(spec='{"phase": "tuning"}')
    choices = choose_runs(result, pd.concat([table, tuning.assign(folder="tuning-run")]))
    assert [(c.algo, c.level) for c in choices] == [("qtopt", level) for level in LEVELS] + [("sac", lv) for lv in LEVELS]
    by = {(c.algo, c.level): c for c in choices}
    first = by["qtopt", "Excavation-v0"]
    assert (first.method, first.seed, first.final_task_progress) == ("qtopt_maxmin_cat", 4, 66.0)
    assert first.folder == "Excavation-v0/qtopt_maxmin_cat/seed4"  # the dataset's folder column
    assert "CAT improves" in first.reason and "seed 1: 90.0" in first.reason and "median of its 5 runs" in first.reason
    assert by["sac", "ExcavationTrench80cm-v0"].seed == 2
    assert all(c.method == "sac" for c in choices if c.algo == "sac")  # the comparison's SAC, not the shared-CNN arm
    assert [(c.method, c.level) for c in choose_runs(result, dataset.load(folder).run_table, ["td3"])] == [
        ("td3", "Excavation-v0")
    ]
    with pytest.raises(ValueError, match="no comparison arm for algo 'dqn'"):
        choose_runs(result, dataset.load(folder).run_table, ["dqn"])
    # an even count (seed 4 missing in one cell: the stopping rule reads seeds 0-3 everywhere): the lower middle
    progress = {("sac", "ExcavationOrder-v1"): [63.0, 60.0, 62.0, 61.0, 99.0]}  # seeds 1, 3 | 2, 0: seed 3
    folder = write_dataset(tmp_path / "even", progress=progress, drop={("td3", "Excavation-v0", 4)})
    even = choose_runs(analyse_synthetic(folder, registration_path), dataset.load(folder).run_table, ["sac"])
    order = next(c for c in even if c.level == "ExcavationOrder-v1")
    assert order.seed == 3 and "median of its 4 runs" in order.reason and "seed 4" not in order.reason


def test_choose_runs_follows_the_rule_s_default_and_refuses_an_undecided_one(tmp_path: Path, registration_path: str) -> None:
    worse = {("qtopt_maxmin_cat", level): [30.0, 31.0, 32.0, 33.0, 34.0] for level in LEVELS}  # CAT hurts
    folder = write_dataset(tmp_path / "hurts", progress=worse)
    choices = choose_runs(analyse_synthetic(folder, registration_path), dataset.load(folder).run_table, ["qtopt"])
    assert {c.method for c in choices} == {"qtopt_maxmin"} and all("CAT hurts" in c.reason for c in choices)
    few = {("qtopt_maxmin", level, seed) for level in LEVELS for seed in (0, 1, 2)}  # 2 runs per cell: H3 too few
    folder = write_dataset(tmp_path / "few", drop=few)
    with pytest.raises(ValueError, match="not decided yet"):
        choose_runs(analyse_synthetic(folder, registration_path), dataset.load(folder).run_table, ["qtopt"])


def test_export_comparison_applies_the_report_s_options_and_names_a_run_folder_that_is_not_here(
    tmp_path: Path, registration_path: str
) -> None:
    folder = write_dataset(tmp_path / "d")  # default cells: the median run of every cell is seed 2
    kwargs: dict = dict(reps=50, tuning_dataset=folder)  # the synthetic runs' code commit as the tuning phase's
    with pytest.raises(FileNotFoundError, match=re.escape("e.g. qtopt_maxmin_cat seed 2 on Excavation-v0: Excavation-v0/")):
        export_comparison(folder, registration_path, tmp_path / "agents", **kwargs)
    # a run that failed because of the method (the report's --method-failure) has no model: the median of the rest
    runs = pd.read_csv(Path(folder) / "runs.csv", dtype=str, keep_default_na=False)
    runs.loc[runs.run_id == "Excavation-v0/qtopt_maxmin_cat/seed2", "status"] = "failed"
    runs.to_csv(Path(folder) / "runs.csv", index=False)
    failure = ["Excavation-v0/qtopt_maxmin_cat/seed2"]
    with pytest.raises(FileNotFoundError, match=re.escape("e.g. qtopt_maxmin_cat seed 1 on Excavation-v0")):
        export_comparison(folder, registration_path, tmp_path / "agents", method_failures=failure, **kwargs)
    (tmp_path / "tuning").mkdir()  # a tuning phase of another code commit: refused, as the report refuses it
    runs.assign(code_commit="beef").to_csv(tmp_path / "tuning" / "runs.csv", index=False)
    with pytest.raises(ValueError, match="tuning phase's"):
        export_comparison(
            folder,
            registration_path,
            tmp_path / "agents",
            method_failures=failure,
            reps=50,
            tuning_dataset=str(tmp_path / "tuning"),
        )
    assert not (tmp_path / "agents").exists()  # nothing half exported
    # seed 4 not complete everywhere: an interim reading, exported only once the compute is declared spent
    partial = write_dataset(tmp_path / "partial", drop={("td3", "Excavation-v0", 4)})
    with pytest.raises(ValueError, match=r"an interim reading \(k = 4 of 5"):
        export_comparison(partial, registration_path, tmp_path / "agents", reps=50, tuning_dataset=partial)
    with pytest.raises(FileNotFoundError, match=r"are not on this machine(.|\n)*add --reproduce to rerun them here"):
        export_comparison(partial, registration_path, tmp_path / "agents", reps=50, tuning_dataset=partial, stopped=True)
    with pytest.raises(SystemExit):
        main(["--comparison", folder])  # without --registration
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--comparison", folder, "--registration", registration_path])  # both sources


def test_a_chosen_run_whose_folder_is_gone_is_exported_from_its_reproduction(
    tmp_path: Path, registration_path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from stable_baselines3 import TD3

    from sb3_qtopt.experiments import reproduce

    folder = write_dataset(tmp_path / "d")  # the median TD3 run is seed 2; its folder is not here
    model = TD3("CnnPolicy", gym.make(ENV, image_size=(36, 44)), buffer_size=10, seed=5, device="cpu")
    rerun = zoo_run_folder(model, tmp_path / "rerun", "td3")
    asked: list[tuple[list[str], str, int]] = []

    def reproducing(data: dataset.Dataset, run_ids: list[str], sweep_dir: str, n_workers: int) -> list:
        asked.append((list(run_ids), sweep_dir, n_workers))
        original = str(data.run_table.set_index("run_id").folder[run_ids[0]])
        return [reproduce.Reproduction(run_ids[0], str(rerun), original, "c0ffee" * 6 + "ab", 42)]

    monkeypatch.setattr(reproduce, "reproduce", reproducing)
    kwargs: dict = dict(reps=50, tuning_dataset=folder, algos=["td3"])
    with pytest.raises(FileNotFoundError, match=r"add --reproduce(.|\n)*finishing attempts took 0\.03 h"):
        export_comparison(folder, registration_path, tmp_path / "agents", **kwargs)  # without a folder to rerun in
    assert not asked

    def refusing(*args: Any) -> list:
        raise ValueError("the rerun does not reproduce the run")

    monkeypatch.setattr(reproduce, "reproduce", refusing)
    with pytest.raises(ValueError, match="does not reproduce"):
        export_comparison(folder, registration_path, tmp_path / "agents", reproduce_dir="again", **kwargs)
    assert not (tmp_path / "agents").exists()  # nothing exported
    monkeypatch.setattr(reproduce, "reproduce", reproducing)
    (record,) = export_comparison(folder, registration_path, tmp_path / "agents", reproduce_dir="again", n_workers=1, **kwargs)
    assert asked == [(["Excavation-v0/td3/seed2"], "again", 1)]
    assert record.seed == 2 and record.reproduced is not None and "its 42 evaluation episodes equal" in record.reproduced
    assert "Exported from a rerun" in (tmp_path / "agents" / "README.md").read_text()
    agent = TD3.load(tmp_path / "agents" / "td3" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    obs, _ = gym.make(ENV, image_size=(36, 44)).reset(seed=0)
    np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_sac_critics_are_stored_in_float16_and_its_actions_are_unchanged(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    env = gym.make(ENV, image_size=(36, 44))
    model = SAC("CnnPolicy", env, buffer_size=10, seed=3, device="cpu")
    run_dir = zoo_run_folder(model, tmp_path, "sac")
    half = export_agent(run_dir, tmp_path / "half")
    full = export_agent(run_dir, tmp_path / "full", full_precision=True)
    assert half.float16 == ("critic.", "critic_target.") and full.float16 == ()
    # half the critics' float32 bytes saved (their target shares storage with them in both files)
    critic_bytes = 4 * sum(p.numel() for p in model.policy.critic.parameters())
    assert abs(full.exported_bytes - half.exported_bytes - critic_bytes / 2) < 0.02 * full.exported_bytes
    assert "stored in float16" in (tmp_path / "half" / "README.md").read_text()
    source = model.policy.state_dict()
    for record, folder in ((half, "half"), (full, "full")):
        path = tmp_path / folder / "sac" / f"{ENV}_1" / f"{ENV}.zip"
        with zipfile.ZipFile(path) as archive:  # what the file holds: float16 critics, the target sharing them
            stored = th.load(archive.open("policy.pth"), weights_only=True)
        dtype = th.float16 if record.float16 else th.float32
        assert {stored[k].dtype for k in stored if k.startswith(("critic.", "critic_target.")) and k.endswith("weight")} == {
            dtype
        }
        assert {stored[k].dtype for k in stored if k.startswith("actor.") and k.endswith("weight")} == {th.float32}
        online = {k: v for k, v in stored.items() if k.startswith("critic.")}
        assert all(stored["critic_target." + k.partition(".")[2]].data_ptr() == v.data_ptr() for k, v in online.items())
        agent = SAC.load(path, device="cpu")
        state = agent.policy.state_dict()
        for key in state:
            if key.startswith("actor."):
                assert th.equal(state[key], source[key]), key
            elif key.startswith("critic.") and record.float16 and state[key].is_floating_point():
                th.testing.assert_close(state[key], source[key].half().float(), rtol=0, atol=0)
            elif key.startswith("critic."):
                assert th.equal(state[key], source[key]), key
        for seed in range(3):
            obs, _ = env.reset(seed=seed)
            np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_a_cnn_the_actor_shares_with_the_critic_stays_in_float32(tmp_path: Path) -> None:
    from stable_baselines3 import TD3

    env = gym.make(ENV, image_size=(36, 44))
    model = TD3("CnnPolicy", env, buffer_size=10, seed=4, device="cpu", policy_kwargs=dict(share_features_extractor=True))
    run_dir = zoo_run_folder(model, tmp_path, "td3")
    record = export_agent(run_dir, tmp_path / "agents")
    assert record.float16 == ("critic.", "critic_target.")
    agent = TD3.load(tmp_path / "agents" / "td3" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    source, state = model.policy.state_dict(), agent.policy.state_dict()
    shared = [k for k in state if k.startswith("actor.features_extractor.")]
    assert shared and all(th.equal(state[k], source[k]) for k in shared)  # the actor's CNN, read by acting
    head = [k for k in state if k.startswith("critic.qf0.")]
    assert head and not all(th.equal(state[k], source[k]) for k in head)  # the critic's own head is rounded
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(agent.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
