"""The sweep survives a killed worker: no trial lost, none duplicated (embedded journal and PostgreSQL).

Real worker processes run the real claim / heartbeat / complete code path; only the training command
is replaced (``--command-template``) by a script that sleeps and writes the CSV a Zoo run would write.
Set ``SB3_QTOPT_TEST_POSTGRES_URL`` (see ``.ci/postgres.sh``) to also run against PostgreSQL.
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import importlib.metadata
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import optuna
import pytest
import yaml
from optuna.trial import FrozenTrial, TrialState
from test_experiments_git import run_git as _git
from test_experiments_registration import committed_registration, registration_with_yaml

from sb3_qtopt.experiments import dataset, sweep
from sb3_qtopt.experiments.protocols import PROTOCOLS
from sb3_qtopt.experiments.registration import RegistrationError, load_registration
from sb3_qtopt.experiments.trial import (
    RegistrationRef,
    RunLayout,
    RunRecord,
    TrialSpec,
    cpu_type,
    machine_info,
    spec_from_protocol,
    zoo_yaml_entry,
)

#: The registration of the specs the tests enqueue by hand (a sweep refuses trials without one)
REF = RegistrationRef("test", "registrations/test.yml", "0" * 40)


def _specs(methods: list[str], seeds: list[int], protocol: str = "smoke") -> list[TrialSpec]:
    """Registered specs of (method, seed) under a protocol, without reading the Zoo's YAML files."""
    return [spec_from_protocol(m, s, protocol, read_yaml=False, registration=REF) for s in seeds for m in methods]


REPO = Path(__file__).resolve().parent.parent
POSTGRES_URL = os.environ.get("SB3_QTOPT_TEST_POSTGRES_URL")

DUMMY_TRIAL = textwrap.dedent(
    """
    import os, sys, time
    run_dir, method, seed, trial = sys.argv[1:5]
    method = method.replace("/", "-")  # a run_id
    markers = os.environ["SWEEP_TEST_MARKERS"]
    if len(sys.argv) > 5:  # the checkpoint folder, and whether an earlier attempt left a checkpoint there
        checkpoint_dir = sys.argv[5]
        with open(os.path.join(markers, f"checkpoint-{method}-seed{seed}-trial{trial}"), "w") as file:
            file.write(f"{checkpoint_dir}\\n{os.path.exists(os.path.join(checkpoint_dir, 'latest'))}")
    import importlib.util  # where `import sb3_qtopt` would load it from, without importing it (torch)
    with open(os.path.join(markers, f"started-{os.getppid()}-{trial}"), "w") as file:
        file.write(importlib.util.find_spec("sb3_qtopt").origin)
    time.sleep(float(os.environ.get("SWEEP_TEST_SLEEP", "1.5")))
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
    registration = committed_registration(tmp_path)  # 2 methods x 2 settings x 1 tuning seed
    common = [
        "--registration", str(registration), "--phase", "tuning",
        "--sweep-dir", str(sweep_dir), "--study-name", study_name, "--results", str(tmp_path / "results"),
        "--heartbeat-interval", "1", "--grace-period", "3", "--poll-interval", "0.5",
        # run as a module, as the Zoo's trials are (python -m rl_zoo3.train): the current folder comes first on sys.path
        "--command-template", f"{{python}} -m {script.stem} {{run_dir}} {{run_id}} {{seed}} {{trial_number}}",
        *_storage_args(kind),
    ]  # fmt: skip
    env = {**os.environ, "SWEEP_TEST_MARKERS": str(markers), "PYTHONPATH": os.pathsep.join([str(REPO), str(tmp_path)])}
    command = [sys.executable, "-m", "sb3_qtopt.experiments.sweep", *common]

    assert sweep.main([*common, "--n-workers", "0", "--snapshot-code"]) == 0
    assert "enqueued 4 new trial(s)" in capsys.readouterr().out
    assert (sweep_dir / "code" / "sb3_qtopt" / "hyperparams" / "qtopt.yml").is_file()
    assert "excavation_env/excavation.py" in (sweep_dir / "code" / "SHA256SUMS").read_text()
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
    # trials import the snapshot's code, although the workers run in the repository (whose sb3_qtopt a trial
    # started there would import first)
    assert started.read_text() == str(sweep_dir / "code" / "sb3_qtopt" / "__init__.py")

    # Restart a worker in place of the killed one; both drain the queue, the killed trial included.
    workers.append(subprocess.Popen([*command, "--worker"], env=env, cwd=REPO))
    for worker in workers[1:]:
        assert worker.wait(timeout=60) == 0

    # Rerunning the whole command resumes: nothing new to enqueue, nothing run again.
    rerun = subprocess.run([*command, "--n-workers", "1"], env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0, rerun.stderr
    assert "enqueued 0 new trial(s)" in rerun.stdout

    storage = sweep.make_storage(POSTGRES_URL if kind == "postgres" else None, str(sweep_dir))
    study = optuna.load_study(study_name=study_name, storage=storage)
    trials = study.get_trials(deepcopy=False)
    keys = {f"tuning/Excavation-v0/{m}/setting{k}/seed100" for m in ("qtopt_maxmin_cat", "sac") for k in (0, 1)}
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
    done = collections.Counter(p.name.rsplit("-", 1)[0] for p in markers.glob("done-*"))
    assert done == collections.Counter({f"done-{key.replace('/', '-')}-seed100": 1 for key in keys})
    assert not list(markers.glob(f"done-*-trial{killed_trial}"))
    commit = subprocess.run(
        ["git", "-C", str(registration.parent), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    for key in keys:
        record = RunLayout(str(sweep_dir), key).read_record()
        assert record is not None and study.trials[record.trial].state == TrialState.COMPLETE
        assert record.spec.run_id == key
        assert record.spec.registration is not None and record.spec.registration.commit == commit
        # the run records the code snapshot's commit, and the CPU of every attempt
        assert record.code_commit == (sweep_dir / "code" / "SOURCE").read_text().strip()
        assert record.attempts[-1].trial == record.trial and record.attempts[-1].machine == machine_info()


def test_trial_spec_merges_yaml_dicts_and_protocol_and_reaches_the_zoo_as_one_file(tmp_path: Path) -> None:
    protocol = PROTOCOLS["cpu_long"]
    spec = spec_from_protocol("qtopt_maxmin_cat_smooth_smooth", 3, "cpu_long", registration=REF)
    regularizer = spec.hyperparams["critic_regularizer_kwargs"]
    assert regularizer["adversary"] == "smooth" and regularizer["virtual_target"] == "smooth"
    # the YAML's CAT epsilon survives the override of the adversary and target
    yaml_kwargs = zoo_yaml_entry("qtopt", "Excavation-v0").get("critic_regularizer_kwargs", {})
    assert regularizer.get("epsilon") == yaml_kwargs.get("epsilon") == 1.0
    assert spec.hyperparams["batch_size"] == protocol["hyperparams"]["batch_size"]
    assert spec.hyperparams["exploration_fraction"] == 1400 / 37_500  # the protocol's, for qtopt only
    # the YAML's critic with the method's policy settings (a method's cem replaces the YAML's, one level deep)
    policy_kwargs = {"net_arch": [256, 256], "action_selection": "maxmin", "cem": {"output": "best"}}
    assert spec.hyperparams["policy_kwargs"] == policy_kwargs
    assert TrialSpec.from_json(spec.to_json()) == spec
    layout = sweep.RunLayout(str(tmp_path), spec.run_id)
    command = sweep.zoo_command(spec, layout, "/tmp/run", "/tmp/ck")
    assert command[command.index("--seed") + 1] == "3"
    assert "-params" not in command and "--env-kwargs" not in command  # no value as a string argument
    config = yaml.safe_load(Path(command[command.index("--conf-file") + 1]).read_text())["Excavation-v0"]
    assert config["n_timesteps"] == protocol["n_timesteps"] and config["env_kwargs"] == {"image_size": [36, 44]}
    assert config["policy_kwargs"] == policy_kwargs and config["critic_regularizer_kwargs"] == regularizer
    (evaluation, checkpoint) = config["callback"]
    assert evaluation["sb3_qtopt.experiments.callbacks.TaskEvalCallback"]["eval_freq"] == protocol["eval_freq"]
    assert checkpoint["sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback"]["run_id"] == spec.run_id
    assert spec_from_protocol("td3", 0, "cpu").algo == "td3"
    with pytest.raises(ValueError, match="policy_kwargs must be plain data"):
        dataclasses.replace(spec, hyperparams={"policy_kwargs": "dict(net_arch=[1])"})


def test_bad_input_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="storage"):
        sweep.make_storage("not-a-url", str(tmp_path))
    with pytest.raises(ValueError, match="grace_period=2"):
        sweep.Heartbeat(5, 2)
    with pytest.raises(ValueError, match="grace_period=2"):
        sweep.main(["--sweep-dir", str(tmp_path), "--heartbeat-interval", "5", "--grace-period", "2", "--worker"])
    with pytest.raises(ValueError, match="max_retry"):
        sweep.Heartbeat(1, 3, max_retry=-1)


def test_a_resume_on_another_cpu_type_restarts_from_scratch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    layout = sweep.RunLayout(str(tmp_path), "Excavation-v0/td3/seed0")
    checkpoint = tmp_path / "ck"
    first = sweep._attempt(layout, 0, str(checkpoint))
    assert not first.resumed and json.loads((checkpoint / "machine.json").read_text()) == machine_info()
    (checkpoint / "step_000000000150").mkdir()
    (checkpoint / "step_000000000150" / "state.pkl").write_bytes(b"")
    (checkpoint / "latest").write_text("step_000000000150\n")
    same = sweep._attempt(layout, 1, str(checkpoint))
    assert same.resumed and not same.restarted_cpu_changed and (checkpoint / "latest").exists()
    other = {**machine_info(), "isa": "avx2 avx512f amx_tile" if "amx_tile" not in machine_info()["isa"] else "avx2"}
    monkeypatch.setattr(sweep, "machine_info", lambda: other)
    moved = sweep._attempt(layout, 2, str(checkpoint))
    assert moved.restarted_cpu_changed and not moved.resumed
    assert not (checkpoint / "latest").exists()  # the other CPU's checkpoint is gone: the run starts again
    assert json.loads((checkpoint / "machine.json").read_text()) == other
    assert [a.trial for a in sweep._attempts(layout)] == [0, 1, 2]
    record = RunRecord(spec=_specs(["td3"], [0])[0], trial=2, wall_time_s=1, final_return=0, machine=other,
                       attempts=sweep._attempts(layout))  # fmt: skip
    assert record.cpu_types == [cpu_type(other)]  # only the attempts since the restart count


def _open(kind: str, tmp_path: Path, study_name: str, sampler: optuna.samplers.BaseSampler | None = None) -> optuna.Study:
    """One worker's view of a shared study: its own storage object, as in its own process."""
    url = POSTGRES_URL if kind == "postgres" else f"journal:{tmp_path / 'sweep.journal'}"
    storage = sweep.make_storage(url, str(tmp_path))
    return optuna.create_study(storage=storage, study_name=study_name, load_if_exists=True, sampler=sampler)


class FakeClock:
    """A monotonic clock that moves only when the test advances it, so that no stall of the machine
    (however long) can make a trial look stale, nor a fast machine make one look alive."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def _beat(study: optuna.Study, number: int) -> object:
    return study.get_trials(deepcopy=False)[number].user_attrs.get(sweep.HEARTBEAT_ATTR)


def _wait_for_a_beat_other_than(study: optuna.Study, number: int, beat: object) -> None:
    """Wait (real time) until the heartbeat thread has written a beat of trial ``number`` other than ``beat``."""
    deadline = time.monotonic() + 60  # the thread beats every few hundredths of a second
    while _beat(study, number) == beat:
        assert time.monotonic() < deadline, "the heartbeat thread did not beat"
        time.sleep(0.01)


# All times on the watchers' fake clock; they are multiples of 0.5 s, so its arithmetic is exact.
GRACE = 100.0
JUST_OVER = 0.5


@pytest.mark.parametrize("kind", STORAGES)
def test_stale_trial_is_failed_once_and_retried_max_retry_times(tmp_path: Path, kind: str) -> None:
    interval = 0.02  # real seconds between two beats of the heartbeat thread
    clock = FakeClock()  # both watchers' clock: the grace period passes only where the test says so
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    study_a = _open(kind, tmp_path, study_name)
    watcher_a = sweep.Heartbeat(interval, GRACE, max_retry=1, clock=clock)

    class FailedMeanwhile(optuna.samplers.RandomSampler):
        """Worker A fails the first trial after worker B has read it RUNNING, before B's own FAIL is stored."""

        def after_trial(self, study: optuna.Study, trial: FrozenTrial, state: TrialState, values: object) -> None:
            if trial.number == 0:
                assert watcher_a.fail_stale_trials(study_a) == [0]

    study_b = _open(kind, tmp_path, study_name, sampler=FailedMeanwhile(seed=0))
    watcher_b = sweep.Heartbeat(interval, GRACE, max_retry=1, clock=clock)
    assert sweep.enqueue(study_a, _specs(["td3"], [0])) == ["Excavation-v0/td3/seed0"]
    assert study_a.ask().number == 0  # claimed by a worker that dies before its first heartbeat

    assert watcher_a.fail_stale_trials(study_a) == [] and watcher_b.fail_stale_trials(study_b) == []  # first look
    clock.advance(GRACE)
    assert watcher_a.fail_stale_trials(study_a) == [] and watcher_b.fail_stale_trials(study_b) == []  # not over it yet
    clock.advance(JUST_OVER)
    assert watcher_b.fail_stale_trials(study_b) == []  # A failed it first: B's FAIL is rejected, B enqueues nothing
    trials = study_a.get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.WAITING]  # exactly one retry
    assert trials[1].user_attrs["key"] == "Excavation-v0/td3/seed0" and trials[1].system_attrs["retry_history"] == [0]
    assert sweep.enqueue(study_a, _specs(["td3"], [0])) == []  # its retry is waiting

    # The retry runs with a heartbeat: never stale, however long it runs (here 10 grace periods between
    # two looks of worker B), as long as its thread beats between two looks.
    retry = study_a.ask()
    assert retry.number == 1
    with watcher_a.beating(retry, on_lost=lambda: None) as lost:
        _wait_for_a_beat_other_than(study_b, 1, None)
        assert watcher_b.fail_stale_trials(study_b) == []  # first look at the retry
        for _ in range(3):
            _wait_for_a_beat_other_than(study_b, 1, _beat(study_b, 1))
            clock.advance(10 * GRACE)
            assert watcher_b.fail_stale_trials(study_b) == []
    assert not lost.is_set()
    # Its worker dies too: stale once a worker has seen its last beat unchanged for the grace period ...
    assert watcher_b.fail_stale_trials(study_b) == []
    clock.advance(GRACE)
    assert watcher_b.fail_stale_trials(study_b) == []
    clock.advance(JUST_OVER)
    assert watcher_b.fail_stale_trials(study_b) == [1]
    # ... and the second interruption exceeds max_retry=1, so no retry is enqueued ...
    assert [t.state for t in study_a.get_trials()] == [TrialState.FAIL, TrialState.FAIL]
    # ... and rerunning the command enqueues the key afresh.
    assert sweep.enqueue(study_a, _specs(["td3"], [0])) == ["Excavation-v0/td3/seed0"]


@pytest.mark.parametrize("kind", STORAGES)
def test_run_stops_when_another_worker_failed_its_trial(
    tmp_path: Path, kind: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "dummy_trial.py"
    script.write_text(DUMMY_TRIAL)
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("SWEEP_TEST_MARKERS", str(markers))
    monkeypatch.setenv("SWEEP_TEST_SLEEP", "60")
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    study = _open(kind, tmp_path, study_name)
    other_worker = _open(kind, tmp_path, study_name)
    sweep.enqueue(study, _specs(["td3"], [0]))
    trial = sweep._claim(study)
    assert trial is not None
    template = f"{{python}} {script} {{run_dir}} {{method}} {{seed}} {{trial_number}}"
    outcome: list[TrialState] = []
    runner = threading.Thread(
        target=lambda: outcome.append(
            sweep.run_trial(study, trial, str(tmp_path / "sweep"), template, None, sweep.Heartbeat(0.2, 1.5))
        )
    )
    runner.start()
    deadline = time.monotonic() + 30
    while not list(markers.glob("started-*")):
        assert time.monotonic() < deadline, "the trial never started"
        time.sleep(0.05)
    other_worker.tell(trial.number, state=TrialState.FAIL)  # e.g. after this machine stalled
    runner.join(timeout=30)
    assert not runner.is_alive(), "the run was not stopped"
    assert outcome == [TrialState.FAIL]
    assert "run stopped" in capsys.readouterr().out
    assert not list(markers.glob("done-*"))
    assert not (tmp_path / "sweep" / "runs" / "Excavation-v0" / "td3" / "seed0" / "run.json").exists()


def test_claim_fails_the_empty_trial_ask_creates_when_the_queue_emptied_meanwhile(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    study_a, study_b = _open("journal", tmp_path, study_name), _open("journal", tmp_path, study_name)
    sweep.enqueue(study_a, _specs(["td3"], [0]))
    get_trials = study_b.get_trials

    def a_claims_after_b_looked(deepcopy: bool = True, states: tuple[TrialState, ...] | None = None) -> list[FrozenTrial]:
        trials = get_trials(deepcopy=deepcopy, states=states)
        assert study_a.ask().number == 0
        return trials

    monkeypatch.setattr(study_b, "get_trials", a_claims_after_b_looked)
    assert sweep._claim(study_b) is None  # B saw trial 0 waiting, but A popped it
    monkeypatch.undo()
    trials = study_a.get_trials()
    assert [t.state for t in trials] == [TrialState.RUNNING, TrialState.FAIL]
    assert trials[1].user_attrs == {"empty_claim": True}
    assert sweep.status(study_a).splitlines()[1].startswith("(empty claim)")
    assert sweep._claim(study_b) is None  # nothing waiting: no trial is created
    assert len(study_a.get_trials()) == 2


# ------------------------------------------------------------------------------------ duplicate guard
def _enqueue_copy(study: optuna.Study, number: int) -> int:
    """Enqueue a second copy of trial ``number``'s key and spec (as two racing enqueues, or a retry
    enqueued beside a trial that was not dead, would); return the copy's number."""
    original = study.get_trials(deepcopy=False)[number]
    study.enqueue_trial(
        {},
        user_attrs={
            sweep.KEY_ATTR: original.user_attrs[sweep.KEY_ATTR],
            sweep.SPEC_ATTR: original.user_attrs[sweep.SPEC_ATTR],
        },
    )
    return len(study.get_trials(deepcopy=False)) - 1


class _FakeRuns:
    """``run_trial`` without a training process: records the trial and completes it with value 1.0."""

    def __init__(self) -> None:
        self.ran: list[tuple[int, str]] = []

    def __call__(self, study: optuna.Study, trial: optuna.Trial, *args: object) -> TrialState:
        self.ran.append((trial.number, trial.user_attrs[sweep.KEY_ATTR]))
        study.tell(trial, 1.0)
        return TrialState.COMPLETE


def test_a_key_enqueued_twice_runs_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study = _open("journal", tmp_path, f"test-{uuid.uuid4().hex[:8]}")
    assert sweep.enqueue(study, _specs(["td3", "sac"], [0])) == ["Excavation-v0/td3/seed0", "Excavation-v0/sac/seed0"]
    assert _enqueue_copy(study, 0) == 2
    fake = _FakeRuns()
    monkeypatch.setattr(sweep, "run_trial", fake)
    heartbeat = sweep.Heartbeat(1.0, GRACE, clock=FakeClock())
    assert sweep.work(study, str(tmp_path / "sweep"), poll_interval=0.0, heartbeat=heartbeat) == 2
    assert fake.ran == [(0, "Excavation-v0/td3/seed0"), (1, "Excavation-v0/sac/seed0")]  # the copy #2 was claimed, not run
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.COMPLETE, TrialState.FAIL]
    assert trials[2].user_attrs["dropped_as_duplicate_of"] == 0
    assert sweep.enqueue(study, _specs(["td3", "sac"], [0])) == []  # and nothing to enqueue again


def test_a_waiting_copy_of_a_key_another_worker_runs_is_dropped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    study, other_worker = _open("journal", tmp_path, study_name), _open("journal", tmp_path, study_name)
    sweep.enqueue(study, _specs(["td3"], [0]))
    claimed = sweep._claim(other_worker)
    assert claimed is not None and claimed.number == 0
    running: optuna.Trial = claimed
    assert _enqueue_copy(study, 0) == 1

    class OtherWorkerFinishes(sweep.Heartbeat):
        """The other worker completes its trial while this one waits for the last running trial."""

        looks = 0

        def fail_stale_trials(self, study: optuna.Study) -> list[int]:
            self.looks += 1
            if self.looks == 2:  # the look after this worker dropped the copy
                other_worker.tell(running, 5.0)
            return super().fail_stale_trials(study)

    fake = _FakeRuns()
    monkeypatch.setattr(sweep, "run_trial", fake)
    heartbeat = OtherWorkerFinishes(1.0, GRACE, clock=FakeClock())
    assert sweep.work(study, str(tmp_path / "sweep"), poll_interval=0.0, heartbeat=heartbeat) == 0
    assert fake.ran == []
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL]
    assert trials[0].value == 5.0 and trials[1].user_attrs["dropped_as_duplicate_of"] == 0


def test_duplicate_of_names_the_complete_copy_or_the_running_one_with_the_smaller_number(tmp_path: Path) -> None:
    study_name = f"test-{uuid.uuid4().hex[:8]}"
    study, other_worker = _open("journal", tmp_path, study_name), _open("journal", tmp_path, study_name)
    sweep.enqueue(study, _specs(["td3", "sac"], [0]))  # #0 td3, #1 sac
    assert [_enqueue_copy(study, 0), _enqueue_copy(study, 0)] == [2, 3]  # td3 copies
    claimed = [sweep._claim(worker) for worker in (study, other_worker, study, other_worker)]
    assert [t.number for t in claimed if t is not None] == [0, 1, 2, 3]  # all RUNNING

    def duplicate_of(watcher: optuna.Study, number: int) -> int | None:
        other = sweep._duplicate_of(watcher, number, "Excavation-v0/td3/seed0")
        return None if other is None else other.number

    study.tell(1, 1.0)  # sac complete: another key's trial is no duplicate
    # Workers claimed several copies of td3 at once: the smallest number runs, whoever looks first.
    assert duplicate_of(other_worker, 3) == 0 and duplicate_of(study, 2) == 0
    assert duplicate_of(study, 0) is None  # #2 and #3 are running too, but they are later copies
    study.tell(0, state=TrialState.FAIL)  # #0 dies: a failed copy does not count, the next one wins
    assert duplicate_of(study, 2) is None
    assert duplicate_of(other_worker, 3) == 2
    # A complete copy beats every other copy, a smaller running one too.
    study.tell(3, 2.0)
    assert duplicate_of(study, 2) == 3


# ------------------------------------------------------------------------------ a run is complete when
def _task_eval_csv(path: Path, rows: list[tuple[int, float]]) -> None:
    """A TaskEvalCallback summary CSV with its real columns, ``(timesteps, mean_return)`` per row."""
    from sb3_qtopt.experiments.callbacks import SUMMARY_COLUMNS

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(SUMMARY_COLUMNS), restval="0.5")
        writer.writeheader()
        writer.writerows({"timesteps": step, "mean_return": value} for step, value in rows)


def test_final_return_is_the_last_evaluation_and_none_before_the_last_step(tmp_path: Path) -> None:
    assert sweep.final_return(str(tmp_path)) is None  # no CSV yet
    csv_path = tmp_path / "td3" / "Excavation-v0_1" / "task_eval.csv"
    _task_eval_csv(csv_path, [])
    assert sweep.final_return(str(tmp_path)) is None  # a header only
    _task_eval_csv(csv_path, [(150, 3.0), (300, -2.0)])
    assert sweep.final_return(str(tmp_path)) == -2.0  # the last row's, not the best or the first
    assert sweep.final_return(str(tmp_path), n_timesteps=300) == -2.0  # at the last step
    assert sweep.final_return(str(tmp_path), n_timesteps=301) is None  # before it: interrupted
    _task_eval_csv(csv_path, [(150, 3.0), (304, -2.0)])  # the Zoo can step past n_timesteps (n_envs > 1)
    assert sweep.final_return(str(tmp_path), n_timesteps=300) == -2.0


@pytest.mark.parametrize("last_step", [150, 300])
def test_a_zoo_run_that_exits_0_before_its_last_step_is_not_complete(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, last_step: int
) -> None:
    """The RL Zoo exits with status 0 after a Ctrl-C (KeyboardInterrupt) too: such a run is a FAIL (and is
    retried), not a COMPLETE trial with the return of its last evaluation before the interruption."""
    study = _open("journal", tmp_path, f"test-{uuid.uuid4().hex[:8]}")
    sweep.enqueue(study, _specs(["td3"], [0]))
    n_timesteps = study.trials[0].user_attrs["spec"]["n_timesteps"]
    assert n_timesteps == 300
    rows = tmp_path / "rows.csv"
    _task_eval_csv(rows, [(step, float(step)) for step in range(150, last_step + 1, 150)])
    writes_rows_and_exits_0 = (
        "import os, shutil, sys; folder = os.path.join(sys.argv[1], 'td3', 'Excavation-v0_1'); "
        "os.makedirs(folder); shutil.copy(sys.argv[2], os.path.join(folder, 'task_eval.csv'))"
    )
    monkeypatch.setattr(
        sweep,
        "zoo_command",
        lambda spec, layout, run_dir, checkpoint_dir=None: [sys.executable, "-c", writes_rows_and_exits_0, run_dir, str(rows)],
    )
    trial = sweep._claim(study)
    assert trial is not None
    sweep_dir = tmp_path / "sweep"
    state = sweep.run_trial(study, trial, str(sweep_dir), sweep.DEFAULT_COMMAND, None, sweep.Heartbeat(1.0, GRACE))
    stored = study.get_trials()[0]
    assert stored.user_attrs["returncode"] == 0
    marker = sweep_dir / "runs" / "Excavation-v0" / "td3" / "seed0" / "run.json"
    if last_step < n_timesteps:
        assert state == stored.state == TrialState.FAIL
        assert not marker.exists()
    else:
        assert state == stored.state == TrialState.COMPLETE
        assert stored.value == 300.0 and json.loads(marker.read_text())["final_return"] == 300.0
        assert json.loads(marker.read_text())["spec"]["registration"]["commit"] == REF.commit
        machine = json.loads(marker.read_text())["machine"]  # runs are exact only on one kind of CPU
        assert machine["cpu"] and machine["torch"] == importlib.metadata.version("torch")


# ---------------------------------------------------------------------------------------- code snapshot
#: A tiny stand-in for the repository: the snapshot's two packages and the top-level RL Zoo YAML folder
FAKE_TREE = {
    "excavation_env/__init__.py": "ENV = 1\n",
    "sb3_qtopt/__init__.py": "VERSION = 1\n",
    "sb3_qtopt/experiments/sweep.py": "STEPS = 300\n",
    "hyperparams/qtopt.yml": "Excavation-v0:\n  batch_size: 32\n",
    "README.md": "not part of a snapshot\n",
}


def _sums(files: dict[str, str]) -> str:
    """The SHA256SUMS of a snapshot of ``files`` (a FAKE_TREE): its packages, with the YAML files inside sb3_qtopt."""
    import hashlib

    snapshot = {
        path.replace("hyperparams/", "sb3_qtopt/hyperparams/", 1): text
        for path, text in files.items()
        if path.split("/")[0] in (*sweep.SNAPSHOT_PACKAGES, "hyperparams")
    }
    return "".join(f"{hashlib.sha256(text.encode()).hexdigest()}  {path}\n" for path, text in sorted(snapshot.items()))


@pytest.fixture
def fake_repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, str]:
    """FAKE_TREE committed in a new git repository, and the packages' import paths pointed at it (the
    snapshot of the working tree copies the imported packages); returns the repository and its commit."""
    import excavation_env
    import sb3_qtopt
    import sb3_qtopt.zoo

    repo = tmp_path / "repo"
    for path, text in FAKE_TREE.items():
        (repo / path).parent.mkdir(parents=True, exist_ok=True)
        (repo / path).write_text(text)
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "fake tree")
    # byte code next to the sources, as any import leaves it: never part of the snapshot
    (repo / "sb3_qtopt" / "__pycache__").mkdir()
    (repo / "sb3_qtopt" / "__pycache__" / "__init__.cpython-311.pyc").write_bytes(b"\0")
    monkeypatch.setattr(sb3_qtopt, "__file__", str(repo / "sb3_qtopt" / "__init__.py"))
    monkeypatch.setattr(excavation_env, "__file__", str(repo / "excavation_env" / "__init__.py"))
    monkeypatch.setattr(sb3_qtopt.zoo, "hyperparams_dir", lambda: repo / "hyperparams")
    return repo, _git(repo, "rev-parse", "HEAD")


def _fresh_checkout(code: Path) -> None:
    """What a clone of the sweep holds: only the fingerprint files of the snapshot are in git."""
    for package in sweep.SNAPSHOT_PACKAGES:
        shutil.rmtree(code / package)


def test_snapshot_is_rebuilt_once_from_its_commit_not_from_the_working_tree(
    fake_repo: tuple[Path, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    repo, commit = fake_repo
    sweep_dir = repo / "logs" / "sweeps" / "smoke"
    code = Path(sweep.snapshot_code(str(sweep_dir)))
    assert code == sweep_dir / "code"
    assert (code / "SOURCE").read_text() == f"{commit}\n"  # the working tree equals the commit
    assert (code / "SHA256SUMS").read_text() == _sums(FAKE_TREE)
    assert (code / "sb3_qtopt" / "hyperparams" / "qtopt.yml").read_text() == FAKE_TREE["hyperparams/qtopt.yml"]

    _fresh_checkout(code)
    edited = {**FAKE_TREE, "sb3_qtopt/__init__.py": "VERSION = 2\n", "hyperparams/qtopt.yml": "Excavation-v0: {}\n"}
    for path in ("sb3_qtopt/__init__.py", "hyperparams/qtopt.yml"):  # uncommitted edits, made after the sweep started
        (repo / path).write_text(edited[path])
    copies: list[str] = []
    copy_from_commit = sweep._copy_from_commit

    def recording(repo: str, commit: str, tmp: str) -> None:
        copies.append(commit)
        copy_from_commit(repo, commit, tmp)

    monkeypatch.setattr(sweep, "_copy_from_commit", recording)
    assert sweep.snapshot_code(str(sweep_dir)) == str(code)
    assert copies == [commit]
    for path, text in FAKE_TREE.items():  # the committed bytes, not the working tree's
        if path != "README.md":
            assert (code / path.replace("hyperparams/", "sb3_qtopt/hyperparams/", 1)).read_text() == text
    assert (code / "SOURCE").read_text() == f"{commit}\n" and (code / "SHA256SUMS").read_text() == _sums(FAKE_TREE)
    assert sorted(p.name for p in sweep_dir.iterdir()) == ["code"]  # no temporary folder left

    # Once rebuilt, the snapshot is reused as it is.
    before = (code / "sb3_qtopt" / "__init__.py").stat()
    assert sweep.snapshot_code(str(sweep_dir)) == str(code)
    assert copies == [commit]
    after = (code / "sb3_qtopt" / "__init__.py").stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    # byte code that an import leaves is not part of it; a changed file is refused, not run
    (code / "sb3_qtopt" / "__pycache__").mkdir()
    (code / "sb3_qtopt" / "__pycache__" / "__init__.cpython-311.pyc").write_bytes(b"\0")
    assert sweep.snapshot_code(str(sweep_dir)) == str(code)
    (code / "excavation_env" / "__init__.py").write_text("EDITED = True\n")
    with pytest.raises(RuntimeError, match="differs from its fingerprint"):
        sweep.snapshot_code(str(sweep_dir))


def test_a_snapshot_of_a_given_commit_holds_its_files_and_serves_only_that_commit(fake_repo: tuple[Path, str]) -> None:
    repo, commit = fake_repo
    (repo / "excavation_env" / "__init__.py").write_text("ENV = 2\n")  # the working tree differs from the commit
    sweep_dir = repo / "logs" / "sweeps" / "rerun"
    code = Path(sweep.snapshot_code(str(sweep_dir), commit[:8]))
    assert (code / "SOURCE").read_text() == f"{commit}\n" and (code / "SHA256SUMS").read_text() == _sums(FAKE_TREE)
    assert (code / "excavation_env" / "__init__.py").read_text() == FAKE_TREE["excavation_env/__init__.py"]
    assert sweep.snapshot_code(str(sweep_dir), commit) == str(code)  # reused
    (code / "SOURCE").unlink()  # a folder whose commit is unknown is not of the commit
    with pytest.raises(RuntimeError, match=f"is of no SOURCE, not of {commit}"):
        sweep.snapshot_code(str(sweep_dir), commit)
    with pytest.raises(ValueError, match="'nope' is not a commit of"):
        sweep.snapshot_code(str(repo / "logs" / "sweeps" / "other"), "nope")


def test_snapshot_whose_fingerprint_does_not_match_its_commit_is_refused(fake_repo: tuple[Path, str]) -> None:
    repo, commit = fake_repo
    code = repo / "logs" / "sweeps" / "smoke" / "code"
    code.mkdir(parents=True)
    (code / "SOURCE").write_text(f"{commit}\n")
    tampered = _sums({**FAKE_TREE, "sb3_qtopt/__init__.py": "VERSION = 2\n"})
    (code / "SHA256SUMS").write_text(tampered)
    with pytest.raises(RuntimeError, match="do not match"):
        sweep.snapshot_code(str(code.parent))
    # nothing half-built is left to run the trials on, and the fingerprint files are kept
    assert sorted(p.name for p in code.parent.iterdir()) == ["code"]
    assert sorted(p.name for p in code.iterdir()) == ["SHA256SUMS", "SOURCE"]
    assert (code / "SHA256SUMS").read_text() == tampered


def test_snapshot_of_uncommitted_files_cannot_be_rebuilt(fake_repo: tuple[Path, str]) -> None:
    repo, _ = fake_repo
    (repo / "excavation_env" / "__init__.py").write_text("ENV = 2\n")  # an uncommitted edit
    sweep_dir = repo / "logs" / "sweeps" / "smoke"
    with pytest.warns(UserWarning, match="cannot be rebuilt"):
        code = Path(sweep.snapshot_code(str(sweep_dir)))
    assert (code / "SOURCE").read_text() == "uncommitted\n"
    assert (code / "excavation_env" / "__init__.py").read_text() == "ENV = 2\n"  # the trials run what was there
    assert (code / "SHA256SUMS").read_text() == _sums({**FAKE_TREE, "excavation_env/__init__.py": "ENV = 2\n"})
    _fresh_checkout(code)
    with pytest.raises(RuntimeError, match="uncommitted files"):
        sweep.snapshot_code(str(sweep_dir))
    (code / "SOURCE").unlink()  # no SOURCE at all: the same
    with pytest.raises(RuntimeError, match="uncommitted files"):
        sweep.snapshot_code(str(sweep_dir))
    assert sorted(p.name for p in code.iterdir()) == ["SHA256SUMS"]


def test_a_restarted_sweep_rebuilds_its_queue_from_the_complete_runs_of_its_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A fresh clone has no journal: the committed dataset's complete runs are not enqueued again."""
    registration = committed_registration(tmp_path)
    results = tmp_path / "results"
    results.mkdir()
    done = "tuning/Excavation-v0/sac/setting1/seed100"
    partial = "tuning/Excavation-v0/sac/setting0/seed100"
    (results / "runs.csv").write_text(f"run_id,status\n{done},complete\n{partial},partial\n")
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(tmp_path / "s")]
    assert sweep.main([*argv, "--results", str(results), "--n-workers", "0"]) == 0
    out = capsys.readouterr().out
    assert "enqueued 3 new trial(s)" in out and done not in out and partial in out


def test_a_sweep_refuses_to_add_runs_on_another_cpu_type(tmp_path: Path) -> None:
    """One CPU type per comparison: complete runs (in the sweep folder or the dataset) fix it."""
    registration = committed_registration(tmp_path)
    specs = load_registration(str(registration)).trials("tuning")
    sweep_dir, results = tmp_path / "s", tmp_path / "results"
    here = cpu_type(machine_info())
    sweep.check_cpu_type(specs, str(sweep_dir), str(results), allow_change=False)  # nothing complete yet
    other = {"cpu": "Some Other CPU", "isa": "avx512f"}
    layout = RunLayout(str(sweep_dir), specs[0].run_id)
    os.makedirs(layout.folder)
    layout.write_record(RunRecord(spec=specs[0], trial=1, wall_time_s=1.0, final_return=0.0, machine=other))
    with pytest.raises(RuntimeError, match=r"CPU type .* is not that of the comparison's complete runs"):
        sweep.check_cpu_type(specs, str(sweep_dir), str(results), allow_change=False)
    sweep.check_cpu_type(specs, str(sweep_dir), str(results), allow_change=True)
    # the dataset's complete runs count too (a fresh clone has no sweep folder), its partial ones do not
    results.mkdir()
    (results / "runs.csv").write_text(
        f"run_id,status,cpu_types\n{specs[1].run_id},partial,{here}\n{specs[2].run_id},complete,Another CPU / avx2\n"
    )
    assert sweep.comparison_cpu_types(specs, str(tmp_path / "fresh"), str(results)) == {"Another CPU / avx2"}
    # runs of this machine's type: accepted
    (results / "runs.csv").write_text(f"run_id,status,cpu_types\n{specs[2].run_id},complete,{here}\n")
    sweep.check_cpu_type(specs, str(tmp_path / "fresh"), str(results), allow_change=False)


def test_the_evaluation_phase_runs_on_the_tuning_commit_only(fake_repo: tuple[Path, str], tmp_path: Path) -> None:
    """The tuning runs' one code commit (run.json records, or the tuning dataset) must be the code's: the
    snapshot's commit, or without one the working tree's."""
    repo, commit = fake_repo
    (repo / ".gitignore").write_text("__pycache__/\n")  # as the project's: byte code is not an edit
    specs = load_registration(str(committed_registration(tmp_path / "reg"))).trials("tuning")
    tuning_dir, results = tmp_path / "tuning", tmp_path / "results"
    layout = RunLayout(str(tuning_dir), specs[0].run_id)
    os.makedirs(layout.folder)
    layout.write_record(RunRecord(spec=specs[0], trial=1, wall_time_s=1.0, final_return=0.0, machine={}, code_commit=commit))
    assert sweep.run_commits(specs, str(tuning_dir), str(results)) == {commit}
    results.mkdir()
    (results / "runs.csv").write_text(f"run_id,status,code_commit\n{specs[1].run_id},complete,beef\nother,complete,cafe\n")
    assert sweep.run_commits(specs, str(tuning_dir), str(results)) == {commit, "beef"}  # not cafe: not a tuning run
    sweep_dir = repo / "logs" / "sweeps" / "eval"
    sweep.check_code(str(sweep_dir), {commit}, "ARGS")  # this checkout is that commit: accepted
    with pytest.raises(RuntimeError, match="complete tuning runs; they have"):  # two commits are not one
        sweep.check_code(str(sweep_dir), {commit, "beef"}, "ARGS")
    with pytest.raises(RuntimeError, match=r"python -m sb3_qtopt\.experiments\.sweep ARGS --code-commit beef$"):
        sweep.check_code(str(sweep_dir), {"beef"}, "ARGS")
    sweep.check_code(str(sweep_dir), {"beef"}, "ARGS", here="beef")  # --code-commit beef, before its snapshot
    (repo / "sb3_qtopt" / "__init__.py").write_text("VERSION = 2\n")  # an uncommitted edit is not the commit
    with pytest.raises(RuntimeError, match=f"{commit}-dirty"):
        sweep.check_code(str(sweep_dir), {commit}, "ARGS")
    _git(repo, "checkout", "--", "sb3_qtopt/__init__.py")
    sweep.snapshot_code(str(sweep_dir))  # a snapshot of the commit: its SOURCE decides
    sweep.check_code(str(sweep_dir), {commit}, "ARGS")
    with pytest.raises(RuntimeError, match=f"code snapshot .* of commit {commit}, the tuning runs' is beef"):
        sweep.check_code(str(sweep_dir), {"beef"}, "ARGS")


def test_the_evaluation_phase_of_a_tuned_registration_checks_the_tuning_runs(tmp_path: Path) -> None:
    """main's check reads the tuning phase's folders beside the evaluation's (<sweep_dir>-tuning, <results>-tuning)."""
    import argparse

    registration = str(committed_registration(tmp_path))
    args = argparse.Namespace(phase="evaluation", registration=registration, n_workers=1)
    sweep_dir, results = tmp_path / "s", tmp_path / "results"
    specs = load_registration(registration).trials("tuning")
    with pytest.raises(RuntimeError, match="complete tuning runs; they have none"):
        sweep._check_phase_code(args, [], str(sweep_dir), str(results), enqueueing=True)
    # a tuning phase with no complete run yet starts on any code
    sweep._check_phase_code(argparse.Namespace(phase="tuning", registration=registration, n_workers=1),
                            specs, str(sweep_dir), str(results), enqueueing=True)  # fmt: skip
    (tmp_path / "results-tuning").mkdir()
    (tmp_path / "results-tuning" / "runs.csv").write_text(f"run_id,status,code_commit\n{specs[0].run_id},complete,beef\n")
    with pytest.raises(RuntimeError, match=r"the tuning runs' beef.*\n.*--registration .*example\.yml --phase evaluation"):
        sweep._check_phase_code(args, [], str(sweep_dir), str(results), enqueueing=True)


def test_a_phase_continued_on_a_fresh_machine_runs_on_its_complete_runs_commit(tmp_path: Path) -> None:
    """A tuning phase resumed where its sweep folder is gone (its complete runs only in the dataset) would have
    snapshotted the checkout's newer commit and mixed two code versions in one phase."""
    import argparse

    registration = str(committed_registration(tmp_path))
    args = argparse.Namespace(phase="tuning", registration=registration, n_workers=2)
    specs = load_registration(registration).trials("tuning")
    results = tmp_path / "results" / "example-tuning"
    results.mkdir(parents=True)
    (results / "runs.csv").write_text(f"run_id,status,code_commit\n{specs[0].run_id},complete,beef\n")
    with pytest.raises(RuntimeError, match=r"the tuning runs' beef: the tuning phase runs on the tuning runs' code"
                       r"(.|\n)*--phase tuning --sweep-dir .* --code-commit beef"):  # fmt: skip
        sweep._check_phase_code(args, specs, str(tmp_path / "fresh"), str(results), enqueueing=True)
    # only enqueueing or running trials is refused; --status is not
    sweep._check_phase_code(argparse.Namespace(phase="tuning", registration=registration, n_workers=0),
                            specs, str(tmp_path / "fresh"), str(results), enqueueing=False)  # fmt: skip
    # and through main, before anything is enqueued or snapshotted
    argv = ["--registration", registration, "--phase", "tuning", "--sweep-dir", str(tmp_path / "fresh"),
            "--results", str(results), "--n-workers", "0"]  # fmt: skip
    with pytest.raises(RuntimeError, match="the tuning runs' beef"):
        sweep.main([*argv, "--snapshot-code"])
    # --code-commit of another commit than the runs': refused before it snapshots it
    with pytest.raises(RuntimeError, match=r"This code is commit [0-9a-f]{40}, the tuning runs' beef"):
        sweep.main([*argv, "--code-commit", "HEAD"])
    with pytest.raises(ValueError, match="'nope' is not a commit of"):
        sweep.main([*argv, "--code-commit", "nope"])
    assert not (tmp_path / "fresh" / "code").exists()


def test_code_commit_runs_the_whole_sweep_command_on_that_commit(
    fake_repo: tuple[Path, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    import sb3_qtopt.zoo

    repo, first = fake_repo
    module = repo / "sb3_qtopt" / "experiments" / "sweep.py"
    module.write_text("import sys\nprint('the later commit', __file__, *sys.argv[1:])\n")  # says where it runs from
    _git(repo, "commit", "-qam", "a later commit")
    later = _git(repo, "rev-parse", "HEAD")
    module.write_text("print('the working tree')\n")  # the checkout differs from both commits
    monkeypatch.setattr(sb3_qtopt.zoo, "hyperparams_dir", lambda: REPO / "hyperparams")  # the registration's YAML
    registration = committed_registration(tmp_path / "registered")
    sweep_dir = tmp_path / "sweep"
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(sweep_dir), "--n-workers", "0"]
    assert sweep.main([*argv, "--code-commit", later[:10], "--results", str(tmp_path / "results")]) == 0
    out = capfd.readouterr().out
    assert f"[sweep] running on commit {later[:12]}: the code snapshot {sweep_dir / 'code'}" in out
    run = " ".join([str(sweep_dir / "code" / "sb3_qtopt" / "experiments" / "sweep.py"), *argv])
    assert f"the later commit {run} --results {tmp_path / 'results'} --snapshot-code\n" in out  # all of it, on the commit
    assert (sweep_dir / "code" / "SOURCE").read_text() == f"{later}\n"
    with pytest.raises(RuntimeError, match=rf"is of {later}, not of {first}: use another sweep folder"):
        sweep.main([*argv, f"--code-commit={first}"])
    with pytest.raises(ValueError, match="--code-commit is for the sweep command"):
        sweep.main(["--worker", "--sweep-dir", str(sweep_dir), "--code-commit", first])


def test_the_dataset_is_exported_each_time_a_run_completes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A session stopped midway (its machine then lost) keeps the complete runs it exported."""
    script = tmp_path / "dummy_trial.py"
    script.write_text(DUMMY_TRIAL)
    (tmp_path / "markers").mkdir()
    monkeypatch.setenv("SWEEP_TEST_MARKERS", str(tmp_path / "markers"))
    monkeypatch.setenv("SWEEP_TEST_SLEEP", "1.0")
    sweep_dir, results = tmp_path / "sweep", tmp_path / "results"
    exported: list[int] = []  # the complete runs in the sweep folder at each export
    real_export = sweep.export

    def counting(sweep_dir: str, out: str, name: str | None = None) -> list[str]:
        exported.append(len(list(Path(sweep_dir).glob("runs/**/run.json"))))
        return real_export(sweep_dir, out, name=name)

    monkeypatch.setattr(sweep, "export", counting)
    registration = committed_registration(tmp_path)  # 4 trials, run one after the other by one worker
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(sweep_dir), "--results"]
    argv += [str(results), "--n-workers", "1", "--poll-interval", "0.2"]
    argv += ["--command-template", f"{{python}} {script} {{run_dir}} {{run_id}} {{seed}} {{trial_number}}"]
    assert sweep.main(argv) == 0
    assert exported[-1] == 4 and exported == sorted(exported) and exported[0] < 4, exported
    table = dataset.read_run_table(str(results))
    assert table is not None and list(table.status) == ["complete"] * 4


def test_a_yaml_edit_refuses_new_trials_but_not_the_restart_of_an_enqueued_sweep(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    registration = registration_with_yaml(tmp_path, monkeypatch)
    repo = registration.parent.parent
    sac = repo / "hyperparams" / "sac.yml"
    edited = sac.read_text().replace("learning_rate: !!float 3e-4", "learning_rate: !!float 1e-3", 1)
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(tmp_path / "s"), "--n-workers", "0"]
    sweep.main([*argv, "--results", str(tmp_path / "r")])  # enqueues every tuning trial
    sac.write_text(edited)
    sweep.main([*argv, "--results", str(tmp_path / "r")])  # nothing new to enqueue: the edit cannot reach a trial
    with pytest.raises(RegistrationError, match="entry for Excavation-v0 differs"):
        sweep.main([*argv, "--results", str(tmp_path / "r"), "--sweep-dir", str(tmp_path / "fresh")])


def test_a_trial_on_a_snapshot_refuses_code_imported_from_elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_qtopt.experiments import trial

    monkeypatch.delenv(trial.SNAPSHOT_ENV, raising=False)
    trial.check_snapshot_imports()  # not a sweep's trial: nothing to check
    monkeypatch.setenv(trial.SNAPSHOT_ENV, str(tmp_path / "code"))
    with pytest.raises(
        RuntimeError, match=r"runs on the code snapshot .*/code, but imported (sb3_qtopt|excavation_env)\S* from "
    ):
        trial.check_snapshot_imports()
    monkeypatch.setenv(trial.SNAPSHOT_ENV, str(REPO))  # this process's packages are the repository's
    trial.check_snapshot_imports()
    monkeypatch.setenv(trial.SNAPSHOT_ENV, str(REPO / "sb3_qtopt"))  # excavation_env is not inside it
    with pytest.raises(RuntimeError, match="imported excavation_env"):
        trial.check_snapshot_imports()
    # a module of the package served from elsewhere (the editable finder's fallback for one the snapshot lacks)
    import types

    stray = types.ModuleType("sb3_qtopt.stray_module")
    stray.__file__ = str(tmp_path / "elsewhere" / "stray_module.py")
    monkeypatch.setitem(sys.modules, "sb3_qtopt.stray_module", stray)
    monkeypatch.setenv(trial.SNAPSHOT_ENV, str(REPO))
    with pytest.raises(RuntimeError, match=r"imported sb3_qtopt\.stray_module from"):
        trial.check_snapshot_imports()


def test_workers_and_trials_of_a_snapshot_import_it_even_from_the_repository(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    for package in ("sb3_qtopt", "excavation_env"):
        (sweep_dir / "code" / package).mkdir(parents=True)
        (sweep_dir / "code" / package / "__init__.py").write_text("")
    probe = "import importlib.util as u; print(u.find_spec('sb3_qtopt').origin, u.find_spec('excavation_env').origin)"
    base = {**os.environ, "SB3_QTOPT_SNAPSHOT": "/elsewhere"}
    # no snapshot: the inherited variable is dropped, nothing else changes
    assert "SB3_QTOPT_SNAPSHOT" not in sweep.snapshot_environment(str(sweep_dir), base)
    (sweep_dir / "code" / "SHA256SUMS").write_text("")
    environment = sweep.snapshot_environment(str(sweep_dir), base)
    assert environment["SB3_QTOPT_SNAPSHOT"] == str(sweep_dir / "code")
    # started in the repository, whose own sb3_qtopt `python -c` / `-m` would find first
    found = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=environment, capture_output=True, text=True)
    assert found.stdout.split() == [str(sweep_dir / "code" / p / "__init__.py") for p in ("sb3_qtopt", "excavation_env")]
    (sweep_dir / "code" / "excavation_env" / "__init__.py").unlink()
    (sweep_dir / "code" / "excavation_env").rmdir()
    with pytest.raises(RuntimeError, match=r"snapshot .* is incomplete"):
        sweep.snapshot_environment(str(sweep_dir), base)
