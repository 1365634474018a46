"""The trial contract: what one training run is (:class:`TrialSpec`) and where its files go (:class:`RunLayout`).

A :class:`TrialSpec` holds everything a worker needs to train one run, as plain data (numbers, strings,
lists, dicts: no ``repr()`` strings, no ``"dict(...)"`` code): the algorithm, the env id and kwargs, the
*complete* hyperparameters (this package's RL Zoo YAML entry merged with the method's and the protocol's
overrides), the seed, the run length, the evaluation schedule and the registration it belongs to. It
round-trips through JSON (``TrialSpec.from_json(spec.to_json()) == spec``; tuples become lists on
construction, so the round trip is exact), which is how it is stored in the sweep's Optuna trials and in
every run's ``run.json``.

The RL Zoo subprocess gets its settings from one generated file per run: :meth:`TrialSpec.zoo_config` is
the content of the hyperparameter YAML passed to ``python -m rl_zoo3.train --conf-file`` (the Zoo reads
``env_kwargs``, the callbacks and ``n_timesteps`` from it), so no value travels as a string argument.

A :class:`RunLayout` names the paths of one run inside a sweep folder::

    <sweep_dir>/runs/<run_id>/            run_id: <env_id>/<method>[/setting<k>]/seed<seed>
        trial<N>/                         the Zoo's log folder (-f) of attempt N (Optuna trial number)
        spec.json                         the run's :class:`TrialSpec`, written when its first attempt starts
        zoo_hyperparams.yml               the Zoo's --conf-file (:meth:`TrialSpec.zoo_config`)
        attempts.jsonl                    one :class:`Attempt` per attempt: its CPU, whether it resumed
        run.json                          written when the run is complete (:class:`RunRecord`)
    and, inside the finishing attempt's Zoo folder, ``evaluations.npz`` (SB3's EvalCallback format)
    <checkpoint_root>/<run_id>/           the run's checkpoints (every attempt resumes from them)
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import glob
import importlib.metadata
import json
import os
import platform
from dataclasses import dataclass, field
from typing import Any

from sb3_qtopt.experiments.protocols import CALLBACK, METHODS, get_protocol

CHECKPOINT_CALLBACK = "sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback"
#: The packages a sweep's code snapshot holds (:func:`sb3_qtopt.experiments.sweep.snapshot_code`)
SNAPSHOT_PACKAGES = ("sb3_qtopt", "excavation_env")
#: The environment variable by which the sweep tells a trial the code snapshot it runs on
SNAPSHOT_ENV = "SB3_QTOPT_SNAPSHOT"
PHASES = ("evaluation", "tuning")
#: The version of :class:`TrialSpec`'s JSON form
SPEC_FORMAT = 2


def plain(value: Any) -> Any:
    """``value`` as JSON would give it back: tuples become lists, so that a spec round-trips exactly."""
    return json.loads(json.dumps(value))


def merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated with ``overrides``; a dict value is merged one level deep into ``base``'s dict."""
    merged = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = {**merged[key], **copy.deepcopy(value)}
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def policy_kwargs_data(value: Any) -> Any:
    """The RL Zoo's ``policy_kwargs: "dict(net_arch=[256, 256])"`` as the dict it stands for.

    The Zoo ``eval``s such strings; a spec holds plain data instead. Only ``dict(key=<literal>, ...)`` is
    accepted (anything else names itself in the error), so no code is run.
    """
    import ast

    if not isinstance(value, str):
        return value

    def data(node: ast.expr) -> Any:
        if isinstance(node, ast.Call):
            if not (isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args):
                raise ValueError(f"policy_kwargs must be a dict or a 'dict(key=literal, ...)' string, got {value!r}")
            return {str(keyword.arg): data(keyword.value) for keyword in node.keywords}
        return ast.literal_eval(node)

    result = data(ast.parse(value.strip(), mode="eval").body)
    if not isinstance(result, dict):
        raise ValueError(f"policy_kwargs must be a dict or a 'dict(key=literal, ...)' string, got {value!r}")
    return result


def zoo_yaml_entry(algo: str, env_id: str) -> dict[str, Any]:
    """The hyperparameters the RL Zoo would use for (algo, env_id): this package's YAML entry where it has
    one (:func:`sb3_qtopt.zoo.config_for`), else the Zoo's own file's entry for the env or its ``default``."""
    import yaml

    from sb3_qtopt.zoo import config_for

    path = config_for(algo, env_id)
    if path is None:
        import rl_zoo3

        path = os.path.join(os.path.dirname(str(rl_zoo3.__file__)), "hyperparams", f"{algo}.yml")
        if not os.path.exists(path):
            return {}
    with open(path) as file:
        content = yaml.safe_load(file) or {}
    entry = dict(content.get(env_id, content.get("default", {})))
    if "policy_kwargs" in entry:
        entry["policy_kwargs"] = policy_kwargs_data(entry["policy_kwargs"])
    return entry


@dataclass(frozen=True)
class EvalSettings:
    """The evaluation schedule of a run (:class:`~sb3_qtopt.experiments.callbacks.TaskEvalCallback`'s arguments)."""

    eval_freq: int
    n_eval_episodes: int
    n_q_states: int
    final_n_eval_episodes: int = 0
    #: first landscape seed of the final evaluation (None: the callback's default, ``FINAL_EVAL_SEED``); a tuning
    #: phase evaluates on other landscapes than the evaluation phase, so that selection never sees the test set
    final_eval_seed: int | None = None

    def callback_kwargs(self) -> dict[str, int]:
        kwargs = {"eval_freq": self.eval_freq, "n_eval_episodes": self.n_eval_episodes, "n_q_states": self.n_q_states}
        if self.final_n_eval_episodes:
            kwargs["final_n_eval_episodes"] = self.final_n_eval_episodes
        if self.final_eval_seed is not None:
            kwargs["final_eval_seed"] = self.final_eval_seed
        return kwargs


@dataclass(frozen=True)
class RegistrationRef:
    """Which committed registration a trial belongs to (:mod:`sb3_qtopt.experiments.registration`)."""

    name: str
    path: str  # relative to the repository root
    commit: str  # the last commit that changed the file
    selection_commit: str = ""  # evaluation trials of a tuned registration: the commit of the selected settings


@dataclass(frozen=True)
class TrialSpec:
    """Everything a worker needs to run one trial; plain data, round-trips through JSON.

    :param method: the method name (a registration's, or :data:`~sb3_qtopt.experiments.protocols.METHODS`).
    :param algo: the RL Zoo algorithm (``qtopt``, ``td3``, ``sac``).
    :param env_id: the Gymnasium id of the level (a level's id is its version).
    :param seed: the training seed.
    :param n_timesteps: the run length in environment steps.
    :param env_kwargs: kwargs of the env.
    :param hyperparams: the complete hyperparameters (no ``callback`` or ``n_timesteps``: see :meth:`zoo_config`).
    :param evaluation: the evaluation schedule.
    :param protocol: the protocol's name (a registration's run settings are named after it).
    :param num_threads: torch threads (``-1``: torch's default).
    :param checkpoint_freq: checkpoint every this many steps (0: never).
    :param phase: ``"evaluation"`` or ``"tuning"``.
    :param setting: the index of a tuning trial's setting (None otherwise).
    :param registration: the registration (the sweep runs no trial without one; None for a spec made by hand,
        e.g. by a benchmark).
    """

    method: str
    algo: str
    env_id: str
    seed: int
    n_timesteps: int
    env_kwargs: dict[str, Any]
    hyperparams: dict[str, Any]
    evaluation: EvalSettings
    protocol: str
    num_threads: int = -1
    checkpoint_freq: int = 0
    phase: str = "evaluation"
    setting: int | None = None
    registration: RegistrationRef | None = None

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"phase must be one of {PHASES}, got {self.phase!r}")
        for name in ("seed", "n_timesteps", "num_threads", "checkpoint_freq"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"TrialSpec.{name} must be an int, got {value!r}")
        for name in ("env_kwargs", "hyperparams"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"TrialSpec.{name} must be a dict, got {getattr(self, name)!r}")
            object.__setattr__(self, name, plain(getattr(self, name)))  # tuples -> lists: exact JSON round trip
        for key in ("callback", "n_timesteps", "env_kwargs"):
            if key in self.hyperparams:
                raise ValueError(f"TrialSpec.hyperparams must not hold {key!r}: it is a field of the spec")
        if isinstance(self.hyperparams.get("policy_kwargs"), str):
            raise ValueError(
                f"policy_kwargs must be plain data, got the string {self.hyperparams['policy_kwargs']!r} "
                "(use policy_kwargs_data)"
            )

    # ------------------------------------------------------------------ identity
    @property
    def run_id(self) -> str:
        """The run's folder below ``<sweep_dir>/runs/`` and its key in the sweep (one trial per run_id completes)."""
        setting = f"/setting{self.setting}" if self.setting is not None else ""
        prefix = "tuning/" if self.phase == "tuning" else ""
        return f"{prefix}{self.env_id}/{self.method}{setting}/seed{self.seed}"

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict[str, Any]:
        return {"format": SPEC_FORMAT, **dataclasses.asdict(self)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrialSpec:
        data = dict(data)
        if data.pop("format", None) != SPEC_FORMAT:
            raise ValueError(f"Not a TrialSpec of format {SPEC_FORMAT}: {sorted(data)}")
        data["evaluation"] = EvalSettings(**data["evaluation"])
        if data.get("registration") is not None:
            data["registration"] = RegistrationRef(**data["registration"])
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"Unknown TrialSpec fields {unknown}; expected {sorted(names)}")
        return cls(**data)

    @classmethod
    def from_json(cls, text: str) -> TrialSpec:
        return cls.from_dict(json.loads(text))

    # ------------------------------------------------------------------ the Zoo's file
    def zoo_config(self, checkpoint_dir: str | None = None, run_id: str | None = None) -> dict[str, Any]:
        """The content of the hyperparameter YAML for ``rl_zoo3.train --conf-file`` (one entry: the env id)."""
        callbacks: list[dict[str, Any]] = [{CALLBACK: self.evaluation.callback_kwargs()}]
        if checkpoint_dir is not None and self.checkpoint_freq > 0:
            kwargs: dict[str, Any] = {"checkpoint_dir": checkpoint_dir, "save_freq": self.checkpoint_freq}
            if run_id is not None:
                kwargs["run_id"] = run_id
            callbacks.append({CHECKPOINT_CALLBACK: kwargs})
        entry = {
            **self.hyperparams,
            "n_timesteps": self.n_timesteps,
            "env_kwargs": self.env_kwargs,
            "callback": callbacks,
        }
        return {self.env_id: entry}


def spec_from_protocol(
    method: str,
    seed: int,
    protocol_name: str,
    read_yaml: bool = True,
    methods: dict[str, dict[str, Any]] | None = None,
    protocol: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    **fields: Any,
) -> TrialSpec:
    """The spec of (method, seed) under a protocol of :mod:`~sb3_qtopt.experiments.protocols`.

    :param method: the method's name in ``methods``.
    :param seed: the training seed.
    :param protocol_name: the protocol's name.
    :param read_yaml: start from the RL Zoo YAML entry (:func:`zoo_yaml_entry`); False: from the overrides alone.
    :param methods: method name -> ``{"algo", "hyperparams"}``; default :data:`METHODS`.
    :param protocol: the protocol's settings; default ``get_protocol(protocol_name)``.
    :param overrides: hyperparameters applied last (a tuning setting, or the setting it selected).
    :param fields: more :class:`TrialSpec` fields (``phase``, ``setting``, ``registration``, ``env_id``).
    """
    methods = METHODS if methods is None else methods
    if method not in methods:
        raise ValueError(f"Unknown method {method!r}: choose from {sorted(methods)}")
    protocol = get_protocol(protocol_name) if protocol is None else protocol
    entry = methods[method]
    env_id = str(fields.pop("env_id") if "env_id" in fields else protocol["env_id"])
    base = zoo_yaml_entry(entry["algo"], env_id) if read_yaml else {}
    for key in ("callback", "n_timesteps", "env_kwargs"):
        base.pop(key, None)
    # the YAML entry, then the method's, the protocol's, the protocol's for this algorithm, the overrides
    method_hyperparams = {k: policy_kwargs_data(v) if k == "policy_kwargs" else v for k, v in entry["hyperparams"].items()}
    hyperparams = merge(base, method_hyperparams)
    hyperparams = merge(hyperparams, protocol.get("hyperparams", {}))
    hyperparams = merge(hyperparams, protocol.get("algo_hyperparams", {}).get(entry["algo"], {}))
    hyperparams = merge(hyperparams, overrides or {})
    evaluation = EvalSettings(
        int(protocol["eval_freq"]),
        int(protocol["n_eval_episodes"]),
        int(protocol["n_q_states"]),
        int(protocol.get("final_n_eval_episodes", 0)),
        None if protocol.get("final_eval_seed") is None else int(protocol["final_eval_seed"]),
    )
    return TrialSpec(
        method=method,
        algo=str(entry["algo"]),
        env_id=env_id,
        seed=int(seed),
        n_timesteps=int(protocol["n_timesteps"]),
        env_kwargs=dict(protocol.get("env_kwargs", {})),
        hyperparams=hyperparams,
        evaluation=evaluation,
        protocol=protocol_name,
        num_threads=int(protocol.get("num_threads", -1)),
        checkpoint_freq=int(protocol.get("checkpoint_freq", 0)),
        **fields,
    )


# ------------------------------------------------------------------------------------------ machine
def machine_info() -> dict[str, str]:
    """The CPU a run (or one attempt of it) ran on.

    Results are exact only on one kind of CPU: another instruction set (AVX2 against AVX-512 or AMX)
    makes oneDNN and the BLAS round differently, so the same seed takes another trajectory.
    """
    info = {"cpu": platform.processor() or platform.machine(), "isa": "", "torch": ""}
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as file:
        for line in file:
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                info["cpu"] = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                info["isa"] = " ".join(f for f in ("avx2", "avx512f", "avx512_bf16", "amx_tile") if f in flags)
                break
    with contextlib.suppress(importlib.metadata.PackageNotFoundError):
        info["torch"] = importlib.metadata.version("torch")
    return info


def cpu_type(machine: dict[str, str]) -> str:
    """The kind of CPU that decides a run's arithmetic: model and instruction-set summary ("" if unknown)."""
    return " / ".join(v for v in (machine.get("cpu", ""), machine.get("isa", "")) if v)


# ------------------------------------------------------------------------------------------ records
@dataclass
class Attempt:
    """One attempt at a run (an Optuna trial): where it ran and whether it resumed a checkpoint."""

    trial: int
    machine: dict[str, str]
    resumed: bool = False
    #: the checkpoint was written on another CPU type: deleted, and the run started from scratch
    restarted_cpu_changed: bool = False


@dataclass
class RunRecord:
    """``run.json``: a complete run's spec, outcome and provenance.

    :param spec: the trial's spec.
    :param trial: the Optuna trial number of the finishing attempt (its folder is ``trial<N>``).
    :param wall_time_s: the finishing attempt's wall-clock time.
    :param final_return: the return of the last evaluation.
    :param machine: the CPU of the finishing attempt.
    :param attempts: every attempt, in order (the finishing one last).
    :param code_commit: the commit of the code the run ran (the sweep's code snapshot), ``<commit>-dirty``
        or ``"uncommitted"`` when it differs from every commit.
    :param excavation_env_version: the ``excavation_env`` package version of that code.
    """

    spec: TrialSpec
    trial: int
    wall_time_s: float
    final_return: float
    machine: dict[str, str]
    attempts: list[Attempt] = field(default_factory=list)
    code_commit: str = ""
    excavation_env_version: str = ""

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["spec"] = self.spec.to_dict()
        return json.dumps(data, indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> RunRecord:
        data = json.loads(text)
        data["spec"] = TrialSpec.from_dict(data["spec"])
        data["attempts"] = [Attempt(**a) for a in data.get("attempts", [])]
        return cls(**data)

    @property
    def cpu_types(self) -> list[str]:
        """The CPU types of every attempt that contributed to the result (a restart from scratch drops the earlier ones)."""
        kept: list[str] = []
        for attempt in self.attempts:
            if attempt.restarted_cpu_changed or not attempt.resumed:
                kept = []
            kept.append(cpu_type(attempt.machine))
        return list(dict.fromkeys(kept or [cpu_type(self.machine)]))


@dataclass(frozen=True)
class RunLayout:
    """The paths of one run in a sweep folder (see the module docstring)."""

    sweep_dir: str
    run_id: str

    @property
    def folder(self) -> str:
        return os.path.join(self.sweep_dir, "runs", self.run_id)

    def attempt_dir(self, trial_number: int) -> str:
        return os.path.join(self.folder, f"trial{trial_number}")

    @property
    def record_path(self) -> str:
        return os.path.join(self.folder, "run.json")

    @property
    def spec_path(self) -> str:
        """The spec, written when the first attempt starts (so that a partial run names its method and seed)."""
        return os.path.join(self.folder, "spec.json")

    @property
    def zoo_config_path(self) -> str:
        return os.path.join(self.folder, "zoo_hyperparams.yml")

    def checkpoint_dir(self, checkpoint_root: str) -> str:
        return os.path.join(checkpoint_root, self.run_id)

    def attempts(self) -> list[str]:
        """The attempt folders, oldest first."""
        folders = glob.glob(os.path.join(self.folder, "trial*"))
        return sorted((f for f in folders if os.path.basename(f)[5:].isdigit()), key=lambda f: int(os.path.basename(f)[5:]))

    @staticmethod
    def eval_csv(attempt_dir: str) -> str | None:
        """The TaskEvalCallback summary CSV of an attempt (inside the Zoo's ``<algo>/<env>_<n>/``), if any."""
        paths = sorted(glob.glob(os.path.join(attempt_dir, "**", "task_eval.csv"), recursive=True))
        return paths[0] if paths else None

    def read_record(self) -> RunRecord | None:
        if not os.path.exists(self.record_path):
            return None
        with open(self.record_path) as file:
            return RunRecord.from_json(file.read())

    def write_record(self, record: RunRecord) -> None:
        """Write ``run.json`` atomically (a kill leaves the old file or the new one, never half of one)."""
        tmp = f"{self.record_path}.{os.getpid()}.tmp"
        with open(tmp, "w") as file:
            file.write(record.to_json())
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, self.record_path)


def check_snapshot_imports() -> None:
    """In a trial that the sweep runs on a code snapshot (:data:`SNAPSHOT_ENV` set), refuse to go on unless this
    process imported the snapshot's packages: a package found first elsewhere on ``sys.path`` (the current
    folder of ``python -m``, a checkout's work tree) would run other code than the run records.

    :raises RuntimeError: a package of :data:`SNAPSHOT_PACKAGES` was imported from outside the snapshot.
    """
    code = os.environ.get(SNAPSHOT_ENV)
    if not code:
        return
    import importlib
    import sys

    root = os.path.realpath(code)
    for package in SNAPSHOT_PACKAGES:
        importlib.import_module(package)
    # every module of the packages loaded so far: the editable install's finder serves a module that the
    # snapshot lacks from the work tree, although its package came from the snapshot
    loaded = [(name, module) for name, module in list(sys.modules.items()) if name.split(".")[0] in SNAPSHOT_PACKAGES]
    for name, module in loaded:
        file = getattr(module, "__file__", None)
        if file is None:  # a namespace package (sb3_qtopt.hyperparams): its path, not a file
            continue
        where = os.path.realpath(file)
        if not where.startswith(root + os.sep):
            raise RuntimeError(
                f"This trial runs on the code snapshot {code}, but imported {name} from {where}: the run would not be "
                f"of the snapshot's code. Start trials outside a folder holding {name} (the sweep runs them in their "
                "run folder)"
            )
