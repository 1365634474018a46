"""The sweep survives a killed worker: no trial lost, none duplicated (embedded journal and PostgreSQL).

Real worker processes run the real claim / heartbeat / complete code path; only the training command
is replaced (``--command-template``) by a script that sleeps and writes the CSV a Zoo run would write.
Set ``SB3_QTOPT_TEST_POSTGRES_URL`` (see ``.ci/postgres.sh``) to also run against PostgreSQL.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from sb3_qtopt.experiments import sweep
from sb3_qtopt.experiments.protocols import FIGURES, PROTOCOLS

REPO = Path(__file__).resolve().parent.parent
POSTGRES_URL = os.environ.get("SB3_QTOPT_TEST_POSTGRES_URL")

DUMMY_TRIAL = textwrap.dedent(
    """
    import os, sys, time
    run_dir, method, seed, trial = sys.argv[1:5]
    markers = os.environ["SWEEP_TEST_MARKERS"]
    with open(os.path.join(markers, f"started-{os.getppid()}-{trial}"), "w") as file:
        file.write(os.environ.get("PYTHONPATH", ""))
    time.sleep(1.5)
    os.makedirs(os.path.join(run_dir, "algo", "Env_1"), exist_ok=True)
    with open(os.path.join(run_dir, "algo", "Env_1", "task_eval.csv"), "w") as file:
        file.write(f"timesteps,mean_return\\n10,0.0\\n20,{seed}\\n")
    open(os.path.join(markers, f"done-{method}-seed{seed}-trial{trial}"), "w").close()
    """
)

STORAGES = ["journal"] + (["postgres"] if POSTGRES_URL else [])


def _storage_args(kind: str) -> list[str]:
    return [] if kind == "journal" else ["--storage", str(POSTGRES_URL)]


@pytest.mark.parametrize("kind", STORAGES)
def test_killed_worker_loses_and_duplicates_nothing(tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    script = tmp_path / "dummy_trial.py"
    script.write_text(DUMMY_TRIAL)
    markers = tmp_path / "markers"
    markers.mkdir()
    sweep_dir = tmp_path / "sweep"
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    common = [
        "--protocol", "smoke", "--methods", "table1", "--seeds", "0", "1",
        "--sweep-dir", str(sweep_dir), "--study-name", study_name,
        "--heartbeat-interval", "1", "--grace-period", "3", "--poll-interval", "0.5",
        "--command-template", f"{{python}} {script} {{run_dir}} {{method}} {{seed}} {{trial_number}}",
        *_storage_args(kind),
    ]  # fmt: skip
    env = {**os.environ, "SWEEP_TEST_MARKERS": str(markers), "PYTHONPATH": str(REPO)}
    command = [sys.executable, "-m", "sb3_qtopt.experiments.sweep", *common]

    assert sweep.main([*common, "--n-workers", "0", "--snapshot-code"]) == 0
    assert "enqueued 8 new trial(s)" in capsys.readouterr().out
    assert (sweep_dir / "code" / "sb3_qtopt" / "hyperparams" / "qtopt.yml").is_file()
    assert "excavation_env/excavation.py" in (sweep_dir / "code" / "SHA256SUMS").read_text()
    assert (sweep_dir / "protocol_smoke.json").is_file()
    # Enqueueing again is idempotent.
    assert sweep.main([*common, "--n-workers", "0"]) == 0
    assert "enqueued 0 new trial(s)" in capsys.readouterr().out

    workers = [subprocess.Popen([*command, "--worker"], env=env, cwd=REPO) for _ in range(2)]
    victim = workers[0]
    deadline = time.time() + 30
    while not list(markers.glob(f"started-{victim.pid}-*")):
        assert time.time() < deadline, "the first worker never started a trial"
        time.sleep(0.05)
    time.sleep(0.3)  # midway through its first trial
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    started = next(markers.glob(f"started-{victim.pid}-*"))
    killed_trial = int(started.name.rsplit("-", 1)[1])
    assert started.read_text().split(os.pathsep)[0] == str(sweep_dir / "code")  # trials run on the snapshot

    # Restart a worker in place of the killed one; both drain the queue, the killed trial included.
    workers.append(subprocess.Popen([*command, "--worker"], env=env, cwd=REPO))
    for worker in workers[1:]:
        assert worker.wait(timeout=60) == 0

    # Rerunning the whole command resumes: nothing new to enqueue, nothing run again.
    rerun = subprocess.run([*command, "--n-workers", "1"], env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0, rerun.stderr
    assert "enqueued 0 new trial(s)" in rerun.stdout

    storage = sweep.make_storage(POSTGRES_URL if kind == "postgres" else None, str(sweep_dir), 1, 3)
    study = optuna.load_study(study_name=study_name, storage=storage)
    trials = study.get_trials(deepcopy=False)
    keys = {f"{m}/seed{s}" for m in FIGURES["table1"]["methods"] for s in (0, 1)}
    complete = collections.Counter(t.user_attrs["key"] for t in trials if t.state == TrialState.COMPLETE)
    assert complete == collections.Counter({key: 1 for key in keys})  # none lost, none duplicated
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    for t in trials:
        if t.state == TrialState.COMPLETE:
            assert t.value == t.user_attrs["spec"]["seed"]  # the value is the run's final evaluation return
    # The killed worker's trial was failed as stale and retried under the same key.
    killed = study.trials[killed_trial]
    assert killed.state == TrialState.FAIL
    retries = [t for t in trials if t.system_attrs.get("failed_trial") == killed_trial]
    assert len(retries) == 1 and retries[0].user_attrs["key"] == killed.user_attrs["key"]
    assert retries[0].state == TrialState.COMPLETE

    # Outputs: exactly one finished training process per key (the killed one died with its worker).
    done = collections.Counter("/".join(p.name.split("-")[1:3]) for p in markers.glob("done-*"))
    assert done == collections.Counter({key: 1 for key in keys})
    assert not list(markers.glob(f"done-*-trial{killed_trial}"))
    for key in keys:
        method, seed = key.split("/")
        marker = json.loads((sweep_dir / "runs" / method / seed / "complete.json").read_text())
        assert study.trials[marker["trial_number"]].state == TrialState.COMPLETE
        assert marker["key"] == key


def test_trial_spec_merges_yaml_dicts_and_protocol() -> None:
    protocol = PROTOCOLS["cpu"]
    spec = sweep.trial_spec("qtopt_maxmin_cat_smooth_smooth", 3, protocol)
    regularizer = spec["hyperparams"]["critic_regularizer_kwargs"]
    assert regularizer["adversary"] == "smooth" and regularizer["virtual_target"] == "smooth"
    # the YAML's CAT epsilon survives the override of the adversary and target
    yaml_kwargs = sweep._zoo_hyperparams("qtopt", "Excavation-v0").get("critic_regularizer_kwargs", {})
    assert regularizer.get("epsilon") == yaml_kwargs.get("epsilon")
    assert spec["hyperparams"]["batch_size"] == protocol["hyperparams"]["batch_size"]
    callback = spec["hyperparams"]["callback"][0]["sb3_qtopt.experiments.callbacks.TaskEvalCallback"]
    assert callback["eval_freq"] == protocol["eval_freq"]
    command = sweep.zoo_command(spec, "/tmp/run")
    assert command[command.index("--seed") + 1] == "3"
    assert command[command.index("-n") + 1] == str(protocol["n_timesteps"])
    assert f"image_size:{protocol['env_kwargs']['image_size']!r}" in command
    assert sweep.trial_spec("td3", 0, protocol)["algo"] == "td3"


def test_bad_input_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="nonsense"):
        sweep.main(["--methods", "nonsense", "--sweep-dir", str(tmp_path), "--n-workers", "0"])
    with pytest.raises(ValueError, match="protocol"):
        sweep.main(["--protocol", "nope", "--sweep-dir", str(tmp_path), "--n-workers", "0"])
    with pytest.raises(ValueError, match="storage"):
        sweep.make_storage("not-a-url", str(tmp_path), 1, 3)
    with pytest.raises(ValueError, match="grace_period"):
        sweep.make_storage(None, str(tmp_path), 5, 2)
