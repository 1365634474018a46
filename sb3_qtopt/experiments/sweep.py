"""A resumable, distributed sweep (a registration's trial set) as trials of an Optuna study.

Usage::

    python -m sb3_qtopt.experiments.sweep --registration registrations/NAME.yml --phase tuning --n-workers 2
    python -m sb3_qtopt.experiments.sweep --registration registrations/NAME.yml --n-workers 2 --snapshot-code
    # a phase continued on the code commit of its complete runs, from a checkout of a later one:
    python -m sb3_qtopt.experiments.sweep --registration registrations/NAME.yml --n-workers 2 --code-commit COMMIT
    # more workers, on this or another machine, sharing one sweep:
    python -m sb3_qtopt.experiments.sweep --registration registrations/NAME.yml --storage postgresql://... --n-workers 4

Each run is one Optuna trial, enqueued idempotently in ``WAITING`` state and carrying its
:class:`~sb3_qtopt.experiments.trial.TrialSpec` (plain JSON) in its user attributes, so any worker with
the package installed can run it. A worker claims the next ``WAITING`` trial with :meth:`optuna.Study.ask`,
which pops it atomically (the storage's ``WAITING -> RUNNING`` transition succeeds for exactly one
worker), runs one RL Zoo training run (``python -m rl_zoo3.train ...``) in a subprocess, and reports
``COMPLETE`` (value: final evaluation return) or ``FAIL`` with :meth:`optuna.Study.tell`. Only public
Optuna API is used, the same for every storage.

Fault tolerance is a heartbeat (:class:`Heartbeat`): while a trial runs its worker sets the trial's user
attribute ``"heartbeat"`` every ``--heartbeat-interval`` seconds; before each claim, and while waiting
for the last trials, every worker fails (``study.tell(number, state=FAIL)``) the running trials whose
heartbeat it has seen unchanged for more than ``--grace-period`` seconds (on its own clock), and
enqueues a copy to be run again with :class:`optuna.storages.RetryHeartbeatStaleTrialCallback` (at most
``MAX_RETRY`` times per key; a retry resumes from the key's checkpoint). So a killed worker loses at
most its running trial, and only since its last checkpoint; the training subprocess dies with its
worker (Linux ``PR_SET_PDEATHSIG``) so it cannot finish behind the sweep's back, and a worker that finds
its own trial failed by another (after a stall longer than the grace period) stops its run. Finished
trials are never run again: enqueueing skips keys that are waiting, running or complete, and a claimed
trial whose key already has a completed (or an older running) trial is dropped. Rerunning the command
resumes: it re-enqueues only keys with no waiting, running or complete trial (for example a crashed
run), then works; trials left running by a sweep that was stopped are failed as stale and retried.

Storage: default is an embedded Optuna journal file ``<sweep_dir>/sweep.journal`` (file-locked appends:
safe for concurrent processes on one machine, no server). Any SQLAlchemy URL (``postgresql://...``,
``sqlite:///...``) uses :class:`optuna.storages.RDBStorage`.

Registration: the sweep enqueues the trial set of a committed, unmodified registration file
(:mod:`sb3_qtopt.experiments.registration`, ``--registration registrations/<name>.yml``, ``--phase``) and
runs no trial without one; every run records the registration's commit, the code's commit and the CPU
of each attempt. A run that would resume a checkpoint written on another CPU type starts from scratch.

Outputs: one folder per run (:class:`~sb3_qtopt.experiments.trial.RunLayout`):
``<sweep_dir>/runs/<run_id>/trial<number>/`` is the Zoo's log folder (``-f``) of one attempt, with
``stdout.log``, its settings in the generated ``zoo_hyperparams.yml``; a finished run writes ``run.json``
and SB3's ``evaluations.npz``. Each time a run completes, and when the local workers finish, the sweep's
dataset is exported to ``results/<name>`` (:mod:`sb3_qtopt.experiments.dataset`), the durable output that
reports read (commit it: a session stopped on a machine that is then lost keeps what was exported); its
complete runs are never enqueued again, also in a fresh clone without the journal.

Code: ``--snapshot-code`` runs the trials on a copy of the checkout's code (:func:`snapshot_code`);
``--code-commit COMMIT`` runs the whole sweep command on a copy of that commit instead (it snapshots the
commit and runs the command again in the snapshot, :func:`run_on_commit`), so that a phase continues on the
code of its complete runs from a checkout of a later commit.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import glob
import importlib.util
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend
from optuna.trial import FrozenTrial, TrialState

from sb3_qtopt.experiments import git
from sb3_qtopt.experiments.dataset import complete_run_ids, complete_runs, export
from sb3_qtopt.experiments.registration import RegistrationError, load_registration, load_selection
from sb3_qtopt.experiments.trial import (
    SNAPSHOT_ENV,
    SNAPSHOT_PACKAGES,
    Attempt,
    RunLayout,
    RunRecord,
    TrialSpec,
    cpu_type,
    machine_info,
)

KEY_ATTR = "key"
SPEC_ATTR = "spec"
#: User attribute of a running trial: Unix time of its last heartbeat
HEARTBEAT_ATTR = "heartbeat"
EMPTY_CLAIM_ATTR = "empty_claim"
DEFAULT_COMMAND = "zoo"
#: Every interruption of a trial (a killed worker, the end of a session) costs one retry; a retry resumes
#: from the trial's checkpoint, so a long sweep can afford many
MAX_RETRY = 20
_ACTIVE = (TrialState.WAITING, TrialState.RUNNING, TrialState.COMPLETE)


# ----------------------------------------------------------------------------------------------- storage
def make_storage(storage: str | None, sweep_dir: str) -> BaseStorage:
    """The sweep's storage: embedded journal file by default, else an SQLAlchemy URL (RDBStorage).

    :param storage: ``None`` (``<sweep_dir>/sweep.journal``), ``journal:PATH`` or an SQLAlchemy URL.
    :param sweep_dir: the sweep's folder.
    """
    if storage is None or storage.startswith("journal:"):
        path = os.path.join(sweep_dir, "sweep.journal") if storage is None else storage[len("journal:") :]
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        return JournalStorage(JournalFileBackend(path))
    if "://" not in storage:
        raise ValueError(
            f"--storage must be an SQLAlchemy URL (postgresql://..., sqlite:///...) or journal:PATH, got {storage!r}"
        )
    # SQLAlchemy 2.1 maps plain postgresql:// to psycopg 3; use psycopg2 when that is what is installed.
    if (
        storage.startswith("postgresql://")
        and importlib.util.find_spec("psycopg") is None
        and importlib.util.find_spec("psycopg2") is not None
    ):
        storage = "postgresql+psycopg2://" + storage[len("postgresql://") :]
    return RDBStorage(storage)


def open_study(storage: BaseStorage, study_name: str) -> optuna.Study:
    # The sweep never samples a parameter: every trial is enqueued with its specification.
    return optuna.create_study(
        storage=storage,
        study_name=study_name,
        direction="maximize",
        load_if_exists=True,
        sampler=optuna.samplers.RandomSampler(seed=0),
    )


class Heartbeat:
    """Which running trials are alive, for any storage, through the public Optuna API.

    While a worker runs a trial it sets the trial's user attribute ``"heartbeat"`` (its Unix time)
    every ``interval`` seconds (:meth:`beating`). :meth:`fail_stale_trials` fails every ``RUNNING``
    trial whose heartbeat this object has seen unchanged for more than ``grace_period`` seconds, timed on
    this process's monotonic clock (no two machines' clocks are compared), and enqueues its retry with
    :class:`optuna.storages.RetryHeartbeatStaleTrialCallback`. A process that starts watching (a
    restarted sweep) therefore fails the trials left running ``grace_period`` seconds after its first
    look.

    Optuna's own heartbeat exists only for :class:`~optuna.storages.RDBStorage` and only inside
    :meth:`optuna.Study.optimize`; this one works the same for the journal storage and for a sweep
    driven by :meth:`optuna.Study.ask` / :meth:`optuna.Study.tell`.

    :param interval: seconds between two heartbeats of a running trial.
    :param grace_period: seconds without a heartbeat after which a running trial is stale.
    :param max_retry: how many times a trial and its retries are retried after going stale (``None``:
        without limit).
    :param clock: the monotonic clock (seconds) that times the grace period; tests pass a fake one.
    """

    def __init__(
        self,
        interval: float = 30,
        grace_period: float = 120,
        max_retry: int | None = MAX_RETRY,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 < interval < grace_period:
            raise ValueError(
                f"Need 0 < heartbeat_interval < grace_period, got heartbeat_interval={interval}, grace_period={grace_period}"
            )
        if max_retry is not None and max_retry < 0:
            raise ValueError(f"max_retry must be None or >= 0, got {max_retry}")
        self.interval = interval
        self.grace_period = grace_period
        self.clock = clock
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            self.retry = RetryHeartbeatStaleTrialCallback(max_retry=max_retry)
        self._watched: dict[int, tuple[Any, float]] = {}  # trial number -> (beat, clock time it was first seen)

    @staticmethod
    def beat_of(trial: FrozenTrial) -> Any:
        """What changes while ``trial`` is alive: its heartbeat."""
        return trial.user_attrs.get(HEARTBEAT_ATTR)

    @contextlib.contextmanager
    def beating(self, trial: optuna.Trial, on_lost: Callable[[], object]) -> Iterator[threading.Event]:
        """Record heartbeats of ``trial`` in a thread while the ``with`` block runs.

        If the trial turns out to be finished (another worker failed it as stale, for example after a
        stall of this machine), the thread calls ``on_lost`` (which stops the training run, so that it
        cannot run beside its retry) and sets the event it yields.

        :param trial: the running trial, owned by this worker.
        :param on_lost: called once, from the heartbeat thread, when the trial is found finished.
        """
        stop, lost = threading.Event(), threading.Event()

        def beat() -> None:
            while True:
                try:
                    trial.set_user_attr(HEARTBEAT_ATTR, time.time())
                except optuna.exceptions.UpdateFinishedTrialError:
                    lost.set()
                    on_lost()
                    return
                except Exception as error:  # e.g. the database restarting: keep beating, the grace period decides
                    print(f"[sweep] heartbeat of trial {trial.number} failed: {error!r}", file=sys.stderr, flush=True)
                if stop.wait(self.interval):
                    return

        thread = threading.Thread(target=beat, name=f"heartbeat-trial{trial.number}", daemon=True)
        thread.start()
        try:
            yield lost
        finally:
            stop.set()
            thread.join()

    def fail_stale_trials(self, study: optuna.Study) -> list[int]:
        """Fail the running trials of ``study`` that are stale, enqueue their retries; return their numbers.

        Exactly one worker fails a stale trial (the storage rejects the second ``RUNNING -> FAIL``
        transition, and a trial finished meanwhile by its own worker cannot be failed), so each stale
        trial is retried once.

        :param study: the sweep's study.
        """
        now = self.clock()
        running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        self._watched = {number: seen for number, seen in self._watched.items() if number in {t.number for t in running}}
        failed = []
        for trial in running:
            beat = self.beat_of(trial)
            if trial.number not in self._watched or self._watched[trial.number][0] != beat:
                self._watched[trial.number] = (beat, now)
                continue
            if now - self._watched[trial.number][1] <= self.grace_period:
                continue
            try:
                failed_trial = study.tell(trial.number, state=TrialState.FAIL)
            except (ValueError, optuna.exceptions.UpdateFinishedTrialError):
                continue  # finished by its worker, or failed by another worker, meanwhile
            del self._watched[trial.number]
            failed.append(trial.number)
            print(f"[sweep] trial {trial.number} {trial.user_attrs.get(KEY_ATTR)}: no heartbeat, failed as stale", flush=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                self.retry(study, failed_trial)
        return failed


# --------------------------------------------------------------------------------------- trial specs
def zoo_command(spec: TrialSpec, layout: RunLayout, run_dir: str, checkpoint_dir: str | None = None) -> list[str]:
    """The RL Zoo training command of one trial, with its settings in one generated file.

    The spec's :meth:`~sb3_qtopt.experiments.trial.TrialSpec.zoo_config` is written to the run's
    ``zoo_hyperparams.yml`` and passed with ``--conf-file``; the command line carries only the Zoo's own
    typed options. With ``checkpoint_dir``, the run checkpoints there and resumes from it.
    """
    import yaml

    os.makedirs(layout.folder, exist_ok=True)
    with open(layout.zoo_config_path, "w") as file:
        yaml.safe_dump(spec.zoo_config(checkpoint_dir, run_id=spec.run_id), file, sort_keys=True)
    return [
        sys.executable, "-m", "rl_zoo3.train",
        "--algo", spec.algo, "--env", spec.env_id, "--seed", str(spec.seed), "-f", run_dir,
        "--conf-file", layout.zoo_config_path,
        "--eval-freq", "-1",  # the Zoo's own EvalCallback is replaced by TaskEvalCallback
        "--num-threads", str(spec.num_threads),
    ]  # fmt: skip


def spec_from_attrs(attrs: dict[str, Any]) -> TrialSpec:
    """The trial's :class:`~sb3_qtopt.experiments.trial.TrialSpec`, from its user attributes."""
    return TrialSpec.from_dict(attrs[SPEC_ATTR])


def enqueue(study: optuna.Study, specs: list[TrialSpec]) -> list[str]:
    """Enqueue every spec whose run has no waiting, running or complete trial; return the keys added.

    :param study: the sweep's study.
    :param specs: the trials (:meth:`sb3_qtopt.experiments.registration.Registration.trials`), in order.
    """
    existing = {t.user_attrs.get(KEY_ATTR) for t in study.get_trials(deepcopy=False, states=_ACTIVE)}
    added = []
    for spec in specs:
        if spec.run_id in existing or spec.run_id in added:
            continue
        study.enqueue_trial({}, user_attrs={KEY_ATTR: spec.run_id, SPEC_ATTR: spec.to_dict()})
        added.append(spec.run_id)
    return added


def _fingerprint(root: str) -> str:
    """``SHA256SUMS`` text of every file under ``root`` except the fingerprint files themselves and byte code
    (``__pycache__``, which an import may leave; a snapshot never holds it)."""
    import hashlib

    sums = []
    for folder, folders, files in sorted(os.walk(root)):
        folders[:] = [name for name in folders if name != "__pycache__"]
        for name in sorted(files):
            if name.endswith(".pyc"):
                continue
            path = os.path.join(folder, name)
            relative = os.path.relpath(path, root)
            if relative in ("SHA256SUMS", "SOURCE"):
                continue
            with open(path, "rb") as file:
                sums.append(f"{hashlib.sha256(file.read()).hexdigest()}  {relative}")
    return "\n".join(sums) + "\n"


def _copy_from_working_tree(tmp: str) -> None:
    import excavation_env
    import sb3_qtopt
    from sb3_qtopt.zoo import hyperparams_dir

    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for package in (sb3_qtopt, excavation_env):
        source = os.path.dirname(os.path.abspath(str(package.__file__)))
        shutil.copytree(source, os.path.join(tmp, os.path.basename(source)), ignore=ignore)
    yaml_target = os.path.join(tmp, "sb3_qtopt", "hyperparams")
    if not os.path.isdir(yaml_target):
        shutil.copytree(hyperparams_dir(), yaml_target, ignore=ignore)


def _copy_from_commit(repo: str, commit: str, tmp: str) -> None:
    """The snapshot's files as committed in ``commit`` (the YAML files inside the package, as installed)."""
    archive = git.archive(repo, commit, *SNAPSHOT_PACKAGES, "hyperparams")
    os.makedirs(tmp)
    subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
    os.replace(os.path.join(tmp, "hyperparams"), os.path.join(tmp, "sb3_qtopt", "hyperparams"))


def _code_repo() -> str | None:
    """The git checkout that the imported ``sb3_qtopt`` lies in, if any."""
    return git.toplevel(os.path.dirname(os.path.abspath(str(sys.modules["sb3_qtopt"].__file__))))


def resolve_commit(commit: str) -> str:
    """The full hash of ``commit`` (a hash, a prefix or a ref) in :func:`_code_repo`'s repository.

    :raises RuntimeError: this code is not in a git checkout.
    :raises ValueError: ``commit`` is not a commit there.
    """
    repo = _code_repo()
    if repo is None:
        raise RuntimeError(f"Code of commit {commit} needs a git checkout; this code is not in one")
    try:
        return git.output(repo, "rev-parse", "--verify", f"{commit}^{{commit}}")
    except subprocess.CalledProcessError as error:
        raise ValueError(f"{commit!r} is not a commit of {repo} (a shallow clone? git fetch it first)") from error


def _rebuild_snapshot(sweep_dir: str, target: str, tmp: str) -> str:
    """A fresh checkout of a sweep started elsewhere: rebuild the copy from its commit (``code/SOURCE``) and
    check it against the committed fingerprint."""
    sums_path, source_path = os.path.join(target, "SHA256SUMS"), os.path.join(target, "SOURCE")
    commit = Path(source_path).read_text().strip() if os.path.exists(source_path) else ""
    if not commit or commit == "uncommitted":
        raise RuntimeError(
            f"{target} holds only the fingerprint of a code snapshot made from uncommitted files; "
            "it cannot be rebuilt: restore the copy, or start a new sweep directory"
        )
    repo = git.toplevel(sweep_dir)
    if repo is None:
        raise RuntimeError(f"{sweep_dir} is not in a git repository: its code snapshot ({commit}) cannot be rebuilt")
    _copy_from_commit(repo, commit, tmp)
    expected = Path(sums_path).read_text()
    if _fingerprint(tmp) != expected:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"The files of commit {commit} do not match {sums_path}: the snapshot cannot be rebuilt")
    # Move the packages in beside the committed fingerprint files (never delete those: a kill here
    # must not turn the sweep into one that snapshots the working tree)
    for package in SNAPSHOT_PACKAGES:
        with contextlib.suppress(FileExistsError, OSError):
            os.replace(os.path.join(tmp, package), os.path.join(target, package))
    shutil.rmtree(tmp, ignore_errors=True)
    if not all(os.path.isdir(os.path.join(target, package)) for package in SNAPSHOT_PACKAGES):
        raise RuntimeError(f"Could not rebuild the code snapshot {target}")
    return target


def _working_tree_commit(repo: str | None, copy: str) -> str:
    """The commit whose files the working-tree copy ``copy`` is, or ``"uncommitted"``."""
    if repo is None:
        return "uncommitted"
    with contextlib.suppress(OSError, subprocess.CalledProcessError):
        commit = git.head_commit(repo)
        tmp_commit = f"{copy}.commit"
        _copy_from_commit(repo, commit, tmp_commit)
        same = _fingerprint(tmp_commit) == _fingerprint(copy)
        shutil.rmtree(tmp_commit, ignore_errors=True)
        if same:
            return commit
    return "uncommitted"


def snapshot_code(sweep_dir: str, commit: str | None = None) -> str:
    """Copy ``sb3_qtopt`` (with its RL Zoo YAML files) and ``excavation_env`` to ``<sweep_dir>/code``, once.

    The workers and their trials then run on that copy (:func:`snapshot_environment`), so edits to the
    working tree made while a long sweep runs cannot change its later trials. ``code/SHA256SUMS`` fingerprints the copy and
    ``code/SOURCE`` names the git commit it was made from (when those files were committed there, else
    ``uncommitted``). Only these two files belong in git: on a fresh clone, where the copy itself is
    missing, it is rebuilt from that commit and checked against the fingerprint, so a sweep resumed in
    another checkout runs exactly the code it started with.

    :param commit: make a new snapshot from this commit of the checkout's repository instead of its working
        tree (to rerun runs of an earlier commit, :mod:`sb3_qtopt.trained_agents`); an existing snapshot
        must be of it.
    :raises RuntimeError: the snapshot's files changed, it cannot be rebuilt, or it is not of ``commit``.
    :raises ValueError: ``commit`` is not a commit of the checkout's repository.
    """
    target = os.path.join(sweep_dir, "code")
    sums_path = os.path.join(target, "SHA256SUMS")
    repo = _code_repo()
    if commit is not None:
        commit = resolve_commit(commit)
        source_path = os.path.join(target, "SOURCE")
        made = Path(source_path).read_text().strip() if os.path.exists(source_path) else "no SOURCE"
        if os.path.exists(target) and made != commit:
            raise RuntimeError(f"The code snapshot {target} is of {made}, not of {commit}: use another sweep folder")
    if all(os.path.isdir(os.path.join(target, package)) for package in SNAPSHOT_PACKAGES):
        if os.path.exists(sums_path) and _fingerprint(target) != Path(sums_path).read_text():
            raise RuntimeError(
                f"The code snapshot {target} differs from its fingerprint {sums_path}: its files changed since it was "
                "made. Delete its package folders (sb3_qtopt, excavation_env) to rebuild them from its commit"
            )
        return target
    tmp = f"{target}.tmp{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    if os.path.exists(sums_path):
        return _rebuild_snapshot(sweep_dir, target, tmp)
    if commit is not None:
        assert repo is not None  # checked above
        _copy_from_commit(repo, commit, tmp)
        source = commit
    else:
        _copy_from_working_tree(tmp)
        source = _working_tree_commit(repo, tmp)
    with open(os.path.join(tmp, "SHA256SUMS"), "w") as file:
        file.write(_fingerprint(tmp))
    with open(os.path.join(tmp, "SOURCE"), "w") as file:
        file.write(source + "\n")
    if source == "uncommitted":
        warnings.warn(
            f"The code snapshot {target} is made from files that differ from the last commit: it cannot be "
            "rebuilt in another checkout. Commit first for a sweep that must continue elsewhere.",
            stacklevel=2,
        )
    shutil.rmtree(target, ignore_errors=True)
    os.replace(tmp, target)
    return target


# ---------------------------------------------------------------------------------------------- worker
def _set_parent_death_signal() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the training process gets SIGKILL when its worker dies, so a killed worker's run stops too."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1


def _claim(study: optuna.Study) -> optuna.Trial | None:
    """The oldest ``WAITING`` trial, now ``RUNNING`` and owned by this worker; None if none is waiting.

    :meth:`optuna.Study.ask` pops the oldest waiting trial atomically (the storage's ``WAITING ->
    RUNNING`` transition succeeds for exactly one worker). When other workers took the last waiting
    trials between the check and the pop, ``ask`` creates a new, empty trial instead: it is failed at
    once, marked with the user attribute ``"empty_claim"``.
    """
    if not study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
        return None
    trial = study.ask()
    if KEY_ATTR in trial.user_attrs:
        return trial
    trial.set_user_attr(EMPTY_CLAIM_ATTR, True)
    study.tell(trial, state=TrialState.FAIL)
    return None


def _duplicate_of(study: optuna.Study, number: int, key: str) -> FrozenTrial | None:
    """A complete trial with the same key, or a running one with a smaller number (it wins the tie)."""
    for other in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.RUNNING)):
        if other.number == number or other.user_attrs.get(KEY_ATTR) != key:
            continue
        if other.state == TrialState.COMPLETE or other.number < number:
            return other
    return None


def final_return(run_dir: str, n_timesteps: int | None = None) -> float | None:
    """Mean evaluation return of the last row of the run's TaskEvalCallback CSV.

    :param run_dir: the attempt's folder.
    :param n_timesteps: if given, None unless the last row is at (or after) this step: the RL Zoo exits
        with status 0 after a ``KeyboardInterrupt`` too, and such a run is not finished.
    """
    import pandas as pd

    path = RunLayout.eval_csv(run_dir)
    if path is None or os.path.getsize(path) == 0:
        return None
    rows = pd.read_csv(path)
    if rows.empty or (n_timesteps is not None and rows.timesteps.iloc[-1] < n_timesteps):
        return None
    return float(rows.mean_return.iloc[-1])


def code_provenance(sweep_dir: str) -> tuple[str, str]:
    """``(commit, excavation_env version)`` of the code the sweep's trials run.

    The commit is the code snapshot's (``code/SOURCE``) where the sweep has one, else the working tree's
    ``HEAD`` (``<commit>-dirty`` when the packages differ from it); the version is ``excavation_env``'s
    ``__version__`` in that code ("unversioned" where it has none: the level ids are the versions then).
    """
    code = os.path.join(sweep_dir, "code")
    if os.path.exists(os.path.join(code, "SOURCE")):
        commit = Path(os.path.join(code, "SOURCE")).read_text().strip()
        package = os.path.join(code, "excavation_env")
    else:
        package = os.path.dirname(os.path.abspath(str(sys.modules["excavation_env"].__file__)))
        commit = "uncommitted"
        repo = git.toplevel(package)
        if repo is not None:
            with contextlib.suppress(OSError, subprocess.CalledProcessError):
                commit = git.head_commit(repo)
                if git.changes(repo, *SNAPSHOT_PACKAGES, "hyperparams"):
                    commit += "-dirty"
    version = "unversioned"
    for name in ("__init__.py", "version.py"):
        with contextlib.suppress(OSError):
            for line in Path(package, name).read_text().splitlines():
                if line.startswith("__version__"):
                    version = line.split("=", 1)[1].strip().strip("\"'")
    return commit, version


def _attempt(layout: RunLayout, trial_number: int, checkpoint_dir: str | None) -> Attempt:
    """Record this attempt (``attempts.jsonl``); a checkpoint written on another CPU type is deleted first.

    Results are exact only on one kind of CPU, so a run that would resume on another CPU type starts from
    scratch instead (flagged ``restarted_cpu_changed``); ``machine.json`` in the checkpoint folder names
    the CPU that wrote its checkpoints.
    """
    from sb3_qtopt.experiments.checkpoint import latest_checkpoint  # imports torch: only where needed

    machine = machine_info()
    attempt = Attempt(trial_number, machine)
    if checkpoint_dir is not None:
        os.makedirs(checkpoint_dir, exist_ok=True)
        machine_path = os.path.join(checkpoint_dir, "machine.json")
        resumable = latest_checkpoint(checkpoint_dir) is not None
        if resumable and os.path.exists(machine_path):
            written_on = json.loads(Path(machine_path).read_text())
            if cpu_type(written_on) != cpu_type(machine):
                print(
                    f"[sweep] {layout.run_id}: its checkpoint was written on {cpu_type(written_on)!r}, this is "
                    f"{cpu_type(machine)!r}: restarting from scratch",
                    flush=True,
                )
                shutil.rmtree(checkpoint_dir)
                os.makedirs(checkpoint_dir)
                attempt.restarted_cpu_changed, resumable = True, False
        attempt.resumed = resumable
        if not resumable:
            Path(machine_path).write_text(json.dumps(machine))
    os.makedirs(layout.folder, exist_ok=True)
    with open(os.path.join(layout.folder, "attempts.jsonl"), "a") as file:
        file.write(json.dumps(dataclasses.asdict(attempt)) + "\n")
    return attempt


def _attempts(layout: RunLayout) -> list[Attempt]:
    path = os.path.join(layout.folder, "attempts.jsonl")
    if not os.path.exists(path):
        return []
    return [Attempt(**json.loads(line)) for line in Path(path).read_text().splitlines() if line.strip()]


def snapshot_environment(sweep_dir: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of the processes that run a sweep's code (its workers and their trials): with a code
    snapshot (:func:`snapshot_code`), the snapshot first on ``PYTHONPATH``, ``PYTHONSAFEPATH=1`` (Python >= 3.11
    then keeps the current folder off ``sys.path``, where ``python -m`` would put it ahead of ``PYTHONPATH``)
    and :data:`~sb3_qtopt.experiments.trial.SNAPSHOT_ENV`, which a trial checks
    (:func:`~sb3_qtopt.experiments.trial.check_snapshot_imports`); without one, ``base`` without that variable.

    :param base: default ``os.environ``.
    :raises RuntimeError: the snapshot is incomplete (never fall through silently to the work tree's code).
    """
    environment = dict(os.environ if base is None else base)
    environment.pop(SNAPSHOT_ENV, None)
    code = os.path.join(sweep_dir, "code")
    if not os.path.exists(os.path.join(code, "SHA256SUMS")):
        return environment
    if not all(os.path.isdir(os.path.join(code, package)) for package in SNAPSHOT_PACKAGES):
        raise RuntimeError(f"The sweep's code snapshot {code} is incomplete: rerun the sweep command to rebuild it")
    environment["PYTHONPATH"] = os.pathsep.join(p for p in (code, environment.get("PYTHONPATH")) if p)
    # no byte code written into the snapshot (its fingerprint covers its files)
    environment.update({"PYTHONSAFEPATH": "1", "PYTHONDONTWRITEBYTECODE": "1", SNAPSHOT_ENV: code})
    return environment


def run_trial(
    study: optuna.Study,
    trial: optuna.Trial,
    sweep_dir: str,
    command_template: str,
    checkpoint_root: str | None = None,
    heartbeat: Heartbeat | None = None,
) -> TrialState:
    """Run one claimed trial to completion in a subprocess, under a heartbeat; report its outcome.

    With ``checkpoint_root`` (and a spec with ``checkpoint_freq``), the run checkpoints to
    ``<checkpoint_root>/<run_id>`` and an earlier attempt's checkpoint there is resumed, if it was written
    on the same CPU type (:func:`_attempt`); the folder is deleted once the trial is complete. A complete
    run writes its :class:`~sb3_qtopt.experiments.trial.RunRecord` (``run.json``) and SB3's
    ``evaluations.npz`` beside its ``task_eval.csv``.

    :param study: the sweep's study.
    :param trial: a trial claimed by this worker (:func:`_claim`).
    :param sweep_dir: the sweep's folder.
    :param command_template: ``"zoo"`` or a command template (see ``--command-template``).
    :param checkpoint_root: folder of the trials' checkpoints, or None for none.
    :param heartbeat: the heartbeat settings; default :class:`Heartbeat`'s.
    """
    heartbeat = heartbeat or Heartbeat()
    attrs = trial.user_attrs  # read once: the heartbeat thread adds to the trial's attributes
    key = attrs[KEY_ATTR]
    spec = spec_from_attrs(attrs)
    if spec.registration is None:
        raise RegistrationError(f"Trial {trial.number} ({key}) has no registration: the sweep runs registered trials only")
    layout = RunLayout(sweep_dir, spec.run_id)
    run_dir = layout.attempt_dir(trial.number)
    os.makedirs(run_dir, exist_ok=True)
    checkpoint_dir = layout.checkpoint_dir(checkpoint_root) if checkpoint_root and spec.checkpoint_freq > 0 else None
    attempt = _attempt(layout, trial.number, checkpoint_dir)
    Path(layout.spec_path).write_text(spec.to_json())
    if command_template == DEFAULT_COMMAND:
        command = zoo_command(spec, layout, run_dir, checkpoint_dir)
    else:
        fields = {
            "method": spec.method,
            "seed": spec.seed,
            "algo": spec.algo,
            "env_id": spec.env_id,
            "n_timesteps": spec.n_timesteps,
            "run_id": spec.run_id,
            "python": sys.executable,
            "run_dir": run_dir,
            "trial_number": trial.number,
            "checkpoint_dir": checkpoint_dir or "",
        }
        command = [part.format(**fields) for part in shlex.split(command_template)]
    for name, attr in (("worker_host", socket.gethostname()), ("worker_pid", os.getpid()), ("run_dir", run_dir)):
        trial.set_user_attr(name, attr)
    environment = snapshot_environment(sweep_dir)
    if spec.num_threads > 0:
        environment.update({"OMP_NUM_THREADS": str(spec.num_threads), "MKL_NUM_THREADS": str(spec.num_threads)})
    start = time.time()
    print(f"[sweep] trial {trial.number} {key}: {shlex.join(command)}", flush=True)
    with open(os.path.join(run_dir, "stdout.log"), "ab") as log:
        # In the run folder: `python -m` puts the current folder first on sys.path, ahead of PYTHONPATH, so a
        # trial started in a checkout would import its work tree's packages instead of the snapshot's
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=environment, cwd=run_dir,
            preexec_fn=_set_parent_death_signal,
        )  # fmt: skip
        with heartbeat.beating(trial, on_lost=process.kill) as lost:
            try:
                returncode = process.wait()
            except BaseException:
                process.kill()
                process.wait()
                raise
    wall_time = time.time() - start
    dropped = f"[sweep] trial {trial.number} was failed by another worker meanwhile; its retry owns the key"
    if lost.is_set():  # e.g. this machine stalled for longer than the grace period
        print(f"{dropped}: run stopped", flush=True)
        return TrialState.FAIL
    finished_at = spec.n_timesteps if command_template == DEFAULT_COMMAND else None
    value = final_return(run_dir, finished_at) if returncode == 0 else None
    try:
        trial.set_user_attr("wall_time_s", wall_time)
        trial.set_user_attr("returncode", returncode)
        if value is None:
            study.tell(trial, state=TrialState.FAIL)
            print(f"[sweep] trial {trial.number} FAILED (returncode {returncode}), see {run_dir}/stdout.log", flush=True)
            return TrialState.FAIL
        commit, env_version = code_provenance(sweep_dir)
        record = RunRecord(
            spec=spec,
            trial=trial.number,
            wall_time_s=wall_time,
            final_return=value,
            machine=attempt.machine,
            attempts=_attempts(layout),
            code_commit=commit,
            excavation_env_version=env_version,
        )
        csv_path = layout.eval_csv(run_dir)
        episodes_csv = os.path.join(os.path.dirname(csv_path), "task_eval_episodes.csv") if csv_path else ""
        if os.path.exists(episodes_csv):
            from sb3_qtopt.experiments.callbacks import write_evaluations_npz

            write_evaluations_npz(episodes_csv, os.path.join(os.path.dirname(episodes_csv), "evaluations.npz"))
        # The record first, then the storage: a kill in between leaves a record of a trial that is not
        # COMPLETE (its retry runs again and replaces the record), never a COMPLETE trial without one
        previous = Path(layout.record_path).read_text() if os.path.exists(layout.record_path) else None
        layout.write_record(record)
        try:
            study.tell(trial, value)
        except BaseException:
            if previous is None:
                os.remove(layout.record_path)
            else:
                Path(layout.record_path).write_text(previous)
            raise
    except (ValueError, optuna.exceptions.UpdateFinishedTrialError):
        # Failed as stale between the run's end and now
        print(f"{dropped}: result dropped", flush=True)
        return TrialState.FAIL
    if checkpoint_dir is not None:
        shutil.rmtree(checkpoint_dir, ignore_errors=True)  # the trial is complete: its checkpoints are not needed
    print(f"[sweep] trial {trial.number} COMPLETE: final return {value:.3f} in {wall_time:.0f} s", flush=True)
    return TrialState.COMPLETE


def work(
    study: optuna.Study,
    sweep_dir: str,
    command_template: str = DEFAULT_COMMAND,
    poll_interval: float = 5.0,
    checkpoint_root: str | None = None,
    heartbeat: Heartbeat | None = None,
) -> int:
    """Worker loop: claim and run trials until none is waiting or running. Returns the number run.

    :param study: the sweep's study.
    :param sweep_dir: the sweep's folder.
    :param command_template: ``"zoo"`` or a command template (see ``--command-template``).
    :param poll_interval: seconds between two looks at the study while others run the last trials.
    :param checkpoint_root: folder of the trials' checkpoints, or None for none.
    :param heartbeat: the heartbeat settings; default :class:`Heartbeat`'s.
    """
    heartbeat = heartbeat or Heartbeat()
    n_run = 0
    while True:
        heartbeat.fail_stale_trials(study)
        trial = _claim(study)
        if trial is None:
            if not study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING)):
                return n_run
            time.sleep(poll_interval)  # others are running: stay to retry theirs if their worker dies
            continue
        duplicate = _duplicate_of(study, trial.number, trial.user_attrs[KEY_ATTR])
        if duplicate is not None:
            trial.set_user_attr("dropped_as_duplicate_of", duplicate.number)
            study.tell(trial, state=TrialState.FAIL)
            continue
        run_trial(study, trial, sweep_dir, command_template, checkpoint_root, heartbeat)
        n_run += 1


def status(study: optuna.Study) -> str:
    """A table of the sweep's keys and their trials' states."""
    rows: dict[str, list[str]] = {}
    for trial in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number):
        key = trial.user_attrs.get(KEY_ATTR, "(empty claim)" if trial.user_attrs.get(EMPTY_CLAIM_ATTR) else "?")
        value = f"={trial.value:.2f}" if trial.value is not None else ""
        rows.setdefault(key, []).append(f"#{trial.number}:{trial.state.name}{value}")
    counts = {state.name: 0 for state in TrialState}
    for trial in study.get_trials(deepcopy=False):
        counts[trial.state.name] += 1
    lines = [f"{key:45s} {' '.join(states)}" for key, states in rows.items()]
    lines.append(", ".join(f"{name}: {n}" for name, n in counts.items() if n))
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--registration",
        default=None,
        help="the sweep's registration file (registrations/<name>.yml), committed and unmodified; "
        "needed to enqueue (sb3_qtopt.experiments.registration)",
    )
    parser.add_argument("--phase", choices=["evaluation", "tuning"], default="evaluation")
    parser.add_argument("--sweep-dir", default=None, help="default: logs/sweeps/<registration name>[-tuning]")
    parser.add_argument("--study-name", default=None, help="default: sweep-<registration name>-<phase>")
    parser.add_argument(
        "--storage", default=None, help="SQLAlchemy URL (postgresql://...) or journal:PATH; default: <sweep-dir>/sweep.journal"
    )
    parser.add_argument("--n-workers", type=int, default=1, help="local worker processes to start (0: only enqueue)")
    parser.add_argument("--worker", action="store_true", help="run one worker in this process (no enqueueing)")
    parser.add_argument("--no-enqueue", action="store_true", help="do not enqueue, only work on what is queued")
    parser.add_argument("--status", action="store_true", help="print the trials and exit")
    parser.add_argument(
        "--snapshot-code",
        action="store_true",
        help="run the trials on a copy of the code made now (<sweep-dir>/code), immune to later edits",
    )
    parser.add_argument(
        "--code-commit",
        default=None,
        metavar="COMMIT",
        help="run this command on the code of COMMIT (snapshotted into <sweep-dir>/code) instead of this checkout's: "
        "to continue a phase on its complete runs' commit from a later checkout",
    )
    parser.add_argument(
        "--checkpoint-dir",
        default=None,
        help="folder of the trials' checkpoints (large: replay buffers; keep it out of git); "
        "default: <sweep-dir>/checkpoints (ignored by git). 'none' disables checkpoints",
    )
    parser.add_argument(
        "--results",
        default=None,
        help="the sweep's dataset (sb3_qtopt.experiments.dataset; default results/<registration name>[-tuning]): "
        "its complete runs are not enqueued again, and it is exported when the local workers finish",
    )
    parser.add_argument(
        "--allow-cpu-change",
        action="store_true",
        help="run on a CPU type other than that of the comparison's complete runs (they must then all be rerun)",
    )
    parser.add_argument("--heartbeat-interval", type=int, default=30)
    parser.add_argument("--grace-period", type=int, default=120)
    parser.add_argument("--poll-interval", type=float, default=10.0)
    parser.add_argument(
        "--command-template",
        default=DEFAULT_COMMAND,
        help="'zoo' (python -m rl_zoo3.train ...) or a command with {python} {run_dir} {run_id} {method} {seed} "
        "{algo} {env_id} {n_timesteps} {trial_number} {checkpoint_dir} fields, e.g. to wrap the run for a cluster; "
        "it runs in the trial's run folder, so give other paths in it absolute",
    )
    return parser


def _complete_records(sweep_dir: str) -> int:
    """How many runs of the sweep folder are complete (have a ``run.json``)."""
    record = os.path.basename(RunLayout(sweep_dir, "").record_path)
    return len(glob.glob(os.path.join(sweep_dir, "runs", "**", record), recursive=True))


def run_workers(
    sweep_dir: str,
    study_name: str,
    n_workers: int,
    options: Sequence[str] = (),
    on_complete: Callable[[], None] | None = None,
    poll_interval: float = 10.0,
) -> int:
    """Run ``n_workers`` local worker processes (``--worker``) on the study until its queue is done; return the
    highest exit status. ``options``: more worker options (``--checkpoint-dir``, ``--storage``, ...).
    ``on_complete`` is called (every ``poll_interval`` seconds at most) when more runs are complete than before.

    The workers too run the snapshot's code, when there is one: what they write for a trial (its Zoo config,
    its run record) then does not change with edits to this checkout while the sweep runs.
    """
    argv = [sys.executable, "-m", "sb3_qtopt.experiments.sweep", "--worker", "--sweep-dir", sweep_dir]
    argv += ["--study-name", study_name, *options]
    environment = snapshot_environment(sweep_dir)
    workers = [subprocess.Popen(argv, env=environment, preexec_fn=_set_parent_death_signal) for _ in range(n_workers)]
    complete = _complete_records(sweep_dir)
    while any(worker.poll() is None for worker in workers):
        with contextlib.suppress(subprocess.TimeoutExpired):
            next(worker for worker in workers if worker.poll() is None).wait(timeout=poll_interval)
        if on_complete is not None and _complete_records(sweep_dir) > complete:
            complete = _complete_records(sweep_dir)
            on_complete()
    return max(worker.wait() for worker in workers)


def _sweep_paths(args: argparse.Namespace, name: str | None) -> tuple[str, str, str]:
    """The sweep folder, the dataset folder and the dataset's name of the registration ``name``'s phase
    (``logs/sweeps/<name>[-tuning]``, ``results/<name>[-tuning]``, ``<name>[-tuning]``) or as given."""
    if args.sweep_dir is None and name is None:
        raise ValueError("--sweep-dir is needed without --registration")
    dataset_name = f"{name}{'-tuning' if args.phase == 'tuning' else ''}"
    sweep_dir = os.path.abspath(args.sweep_dir or os.path.join("logs", "sweeps", dataset_name))
    return sweep_dir, os.path.abspath(args.results or os.path.join("results", dataset_name)), dataset_name


def run_on_commit(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``--code-commit``: snapshot the commit into the sweep folder (:func:`snapshot_code`) and run this command
    again, without ``--code-commit`` and with ``--snapshot-code``, in the snapshot (:func:`snapshot_environment`),
    so that all of it (the trial set built from the commit's RL Zoo YAML files, its checks, the workers, the
    dataset export) is that commit's code, as in a checkout of it. Refuses, before it snapshots anything, a
    commit that is not that of the phase's complete runs (or, for an evaluation phase, the tuning runs')."""
    name, specs = registered_trials(args.registration, args.phase) if args.registration else (None, [])
    sweep_dir, results, _ = _sweep_paths(args, name)
    commit = resolve_commit(args.code_commit)
    _check_phase_code(args, specs, sweep_dir, results, enqueueing=True, here=commit)
    os.makedirs(sweep_dir, exist_ok=True)
    code = snapshot_code(sweep_dir, commit)
    print(f"[sweep] running on commit {commit[:12]}: the code snapshot {code}", flush=True)
    rest, skip = [], False
    for token in argv:  # the command without --code-commit (its value is the snapshot now)
        if skip or token.startswith("--code-commit="):
            skip = False
            continue
        skip = token == "--code-commit"
        if not skip:
            rest.append(token)
    command = [sys.executable, "-m", "sb3_qtopt.experiments.sweep", *rest, "--snapshot-code"]
    sys.stdout.flush()
    return subprocess.call(command, env=snapshot_environment(sweep_dir))


def registered_trials(path: str, phase: str) -> tuple[str, list[TrialSpec]]:
    """The registration's name and trial set of ``phase``; refuses a registration (or, for the evaluation
    of a tuned one, a selection) that is not committed and unmodified."""
    registration = load_registration(path)
    selected = None
    if phase == "evaluation" and registration.tuning is not None:
        selected, selection_commit = load_selection(registration)
        specs = registration.trials(phase, selected)
        return registration.name, [
            dataclasses.replace(spec, registration=dataclasses.replace(spec.registration, selection_commit=selection_commit))
            for spec in specs
            if spec.registration is not None
        ]
    return registration.name, registration.trials(phase, selected)


def fail_left_running(study: optuna.Study, heartbeat: Heartbeat) -> None:
    """Fail the trials left running by a stopped invocation (no heartbeat for a grace period) and retry them."""
    if study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        heartbeat.fail_stale_trials(study)
        time.sleep(heartbeat.grace_period + 1)
        failed = heartbeat.fail_stale_trials(study)
        print(f"[sweep] {len(failed or [])} trial(s) left running without a heartbeat failed and retried", flush=True)


def _enqueue_registered(study: optuna.Study, specs: list[TrialSpec], registration_path: str | None) -> list[str]:
    """:func:`enqueue`, after checking the YAML the new trials inherit (:meth:`Registration.check_yaml_unchanged`).

    Only trials enqueued now take their settings from today's YAML, so a restart of a sweep whose trials are all
    enqueued is not refused for a YAML edit that cannot reach them.
    """
    active = {t.user_attrs.get(KEY_ATTR) for t in study.get_trials(deepcopy=False, states=_ACTIVE)}
    if registration_path is not None and any(spec.run_id not in active for spec in specs):
        load_registration(registration_path).check_yaml_unchanged()
    return enqueue(study, specs)


def comparison_cpu_types(specs: list[TrialSpec], sweep_dir: str, results: str) -> set[str]:
    """The CPU types of the complete runs of ``specs``, in the sweep folder and in the committed dataset."""
    run_ids = {spec.run_id for spec in specs}
    types: set[str] = set()
    for run_id in run_ids:
        record = RunLayout(sweep_dir, run_id).read_record()
        if record is not None:
            types.update(record.cpu_types)
    for value in complete_runs(results, run_ids).cpu_types:
        types.update(t for t in value.split(" | ") if t)
    return types


def check_cpu_type(specs: list[TrialSpec], sweep_dir: str, results: str, allow_change: bool) -> None:
    """Refuse to add runs on another CPU type than the comparison's complete runs (one CPU type per comparison:
    another instruction set rounds differently, so the runs would not be one comparison)."""
    here = cpu_type(machine_info())
    types = comparison_cpu_types(specs, sweep_dir, results)
    if types and here not in types and not allow_change:
        raise RuntimeError(
            f"This machine's CPU type {here!r} is not that of the comparison's complete runs {sorted(types)}: one "
            "CPU type per comparison. Run the sweep on such a machine; --allow-cpu-change adds runs here anyway, "
            "but the complete runs are not rerun by it, so the comparison then mixes CPU types (the report "
            "refuses that): to rerun everything here, start a new sweep folder and dataset"
        )


def run_commits(specs: list[TrialSpec], sweep_dir: str, results: str) -> set[str]:
    """The code commits of the complete runs of ``specs``: their ``run.json`` records in the sweep folder and
    the dataset's ``runs.csv``."""
    run_ids = {spec.run_id for spec in specs}
    commits = {record.code_commit for record in (RunLayout(sweep_dir, r).read_record() for r in run_ids) if record}
    commits.update(complete_runs(results, run_ids).get("code_commit", []))  # none recorded in older tables
    return commits - {""}


def check_code(
    sweep_dir: str, commits: set[str], restart: str, phase: str = "evaluation", whose: str = "tuning", here: str | None = None
) -> None:
    """Refuse to add runs of the ``phase`` on other code than the one commit ``commits`` of the complete
    ``whose`` runs: the code snapshot's commit (``code/SOURCE``), or without one, the working tree's (or
    ``here``, the ``--code-commit`` to snapshot). One code version per comparison: the evaluation phase runs on
    the tuning phase's commit, and a phase continued on a fresh machine (whose sweep folder is gone, its
    complete runs in the dataset) on its own runs' commit.

    :param restart: the sweep's options to give with ``--code-commit``, when there is no snapshot yet.
    """
    if len(commits) != 1:
        raise RuntimeError(
            f"The {phase} phase runs on one code commit, that of the complete {whose} runs; they have "
            f"{sorted(commits) or 'none'}: finish (or export) the {whose} phase on one commit first"
        )
    (commit,) = commits
    snapshot = os.path.exists(os.path.join(sweep_dir, "code", "SOURCE"))
    if here is None or snapshot:
        here, _ = code_provenance(sweep_dir)
    if here == commit:
        return
    if snapshot:
        raise RuntimeError(
            f"The code snapshot {sweep_dir}/code is of commit {here}, the {whose} runs' is {commit}: the {phase} "
            f"phase runs on the {whose} runs' code. Start a new sweep folder from that commit"
        )
    raise RuntimeError(
        f"This code is commit {here}, the {whose} runs' {commit}: the {phase} phase runs on the {whose} runs' "
        f"code. Run it on that commit (the registration, its selection, the sweep folder and the dataset stay "
        f"those of this checkout):\n    python -m sb3_qtopt.experiments.sweep {restart} --code-commit {commit}"
    )


def _restart_options(args: argparse.Namespace, sweep_dir: str, results: str) -> str:
    return (f"--registration {os.path.abspath(args.registration)} --phase {args.phase} --sweep-dir {sweep_dir} "
            f"--results {results} --n-workers {args.n_workers}")  # fmt: skip


def _check_phase_code(
    args: argparse.Namespace,
    specs: list[TrialSpec],
    sweep_dir: str,
    results: str,
    enqueueing: bool,
    here: str | None = None,
) -> None:
    """Before a sweep adds or runs trials: :func:`check_code` against the phase's own complete runs (where it
    has some) and, for the evaluation phase of a tuned registration, against the tuning phase's runs
    (``<sweep_dir>-tuning``, ``<results>-tuning``). ``here``: the ``--code-commit`` to run on."""
    if args.registration is None or not (enqueueing or args.n_workers > 0):
        return
    restart = _restart_options(args, sweep_dir, results)
    own = run_commits(specs, sweep_dir, results)
    if own:
        check_code(sweep_dir, own, restart, phase=args.phase, whose=args.phase, here=here)
    if args.phase != "evaluation":
        return
    registration = load_registration(args.registration)
    if registration.tuning is not None:
        tuned = run_commits(registration.trials("tuning"), f"{sweep_dir}-tuning", f"{results}-tuning")
        check_code(sweep_dir, tuned, restart, here=here)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if args.n_workers < 0:
        raise ValueError(f"--n-workers must be >= 0, got {args.n_workers}")
    if args.code_commit is not None:
        if args.worker:
            raise ValueError("--code-commit is for the sweep command; its workers run on the snapshot it makes")
        return run_on_commit(args, sys.argv[1:] if argv is None else argv)
    enqueueing = not (args.worker or args.status or args.no_enqueue)
    specs: list[TrialSpec] = []
    name = None
    if args.registration is not None:
        name, specs = registered_trials(args.registration, args.phase)  # refuses an unregistered plan
    elif enqueueing:
        raise RegistrationError(
            "The sweep runs registered trials only: pass --registration registrations/<name>.yml, committed "
            "in git (sb3_qtopt.experiments.registration); --worker, --status and --no-enqueue work on a queue"
        )
    sweep_dir, results, dataset_name = _sweep_paths(args, name)
    study_name = args.study_name or f"sweep-{name}-{args.phase}"
    heartbeat = Heartbeat(args.heartbeat_interval, args.grace_period)
    os.makedirs(sweep_dir, exist_ok=True)
    study = open_study(make_storage(args.storage, sweep_dir), study_name)

    if args.status:
        print(status(study))
        return 0
    checkpoint_root = None
    if (args.checkpoint_dir or "").lower() != "none":
        checkpoint_root = os.path.abspath(args.checkpoint_dir or os.path.join(sweep_dir, "checkpoints"))
    if args.worker:
        work(study, sweep_dir, args.command_template, args.poll_interval, checkpoint_root, heartbeat)
        return 0
    _check_phase_code(args, specs, sweep_dir, results, enqueueing)
    if args.snapshot_code or os.path.exists(os.path.join(sweep_dir, "code", "SHA256SUMS")):
        # a sweep that was snapshotted keeps its snapshot (rebuilt from its commit in a fresh clone)
        print(f"[sweep] trials run on the code snapshot {snapshot_code(sweep_dir)}", flush=True)
    # Trials left running by a previous invocation (a stopped session): fail them now and enqueue their
    # retries, instead of when a worker next looks, hours later (#10)
    if args.n_workers > 0:
        check_cpu_type(specs, sweep_dir, results, args.allow_cpu_change)
        fail_left_running(study, heartbeat)
    if enqueueing:
        # the queue is rebuilt from the complete runs: those of the committed dataset (a fresh clone has no
        # journal) and those of this sweep folder
        done = complete_run_ids(results) | {
            s.run_id for s in specs if os.path.exists(RunLayout(sweep_dir, s.run_id).record_path)
        }
        added = _enqueue_registered(study, [spec for spec in specs if spec.run_id not in done], args.registration)
        print(f"[sweep] {study_name}: enqueued {len(added)} new trial(s) {added}", flush=True)
    if args.n_workers == 0:
        return 0
    dataset = (results, dataset_name) if name is not None else None
    return _work_and_export(args, sweep_dir, study, study_name, checkpoint_root, dataset)


def _work_and_export(
    args: argparse.Namespace,
    sweep_dir: str,
    study: optuna.Study,
    study_name: str,
    checkpoint_root: str | None,
    dataset: tuple[str, str] | None,
) -> int:
    """Run the local workers; export the dataset ``(folder, name)`` each time a run completes and at the end."""
    options = ["--phase", args.phase, "--command-template", args.command_template]
    options += ["--heartbeat-interval", str(args.heartbeat_interval), "--grace-period", str(args.grace_period)]
    options += ["--poll-interval", str(args.poll_interval), "--checkpoint-dir", checkpoint_root or "none"]
    if args.storage is not None:
        options += ["--storage", args.storage]

    def export_dataset() -> None:
        if dataset is not None:
            for path in export(sweep_dir, dataset[0], name=dataset[1]):
                print(f"[sweep] wrote {path}", flush=True)

    def export_while_running() -> None:  # never stop the workers (they die with this process) for an export
        try:
            export_dataset()
        except Exception as error:  # reported, and retried at the next completion and at the end
            print(f"[sweep] the dataset export failed, retried later: {type(error).__name__}: {error}", flush=True)

    code = run_workers(sweep_dir, study_name, args.n_workers, options, export_while_running, args.poll_interval)
    print(status(study))
    export_dataset()
    return code


if __name__ == "__main__":
    sys.exit(main())
