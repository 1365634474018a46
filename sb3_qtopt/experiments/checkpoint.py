"""Checkpoints from which an interrupted training run resumes exactly (issue #10).

SB3 and the RL Zoo save the parts of a run that a *user* needs to continue it: the model with its
optimizers (``save``/``load``, ``CheckpointCallback``, the Zoo's ``--save-freq``) and the replay buffer
(``save_replay_buffer``/``load_replay_buffer``, the Zoo's ``--save-replay-buffer``). Continuing from
them (the Zoo's ``-i``) is a different run from the uninterrupted one: it starts a new episode on a
fresh env, with freshly seeded random number generators, a reset evaluation schedule and new CSV
files. :class:`TrialCheckpointCallback` saves with those same functions and adds what they lack: every
RNG (torch, numpy, python, the action space's), the training envs in the middle of their episodes
(wrappers included: ``TimeLimit`` step count, ``Monitor`` statistics and its CSV), the algorithm's
counters and schedules, and the state of the other callbacks of the run that define
``get_checkpoint_state()``/``set_checkpoint_state(state)`` (such as
:class:`~sb3_qtopt.experiments.callbacks.TaskEvalCallback`: its schedule and the CSV rows written so
far, so that no evaluation row is lost or written twice).

Restoring happens *in place*, at the start of ``learn()`` of a model built exactly as the interrupted
one was (the same command): the model's parameters and optimizers are overwritten with
``set_parameters``, the replay buffer with ``load_replay_buffer``, then everything else. Checkpoints are
taken at the start of a rollout (after the previous gradient step, before the next action), where the
state of a run is complete. On CPU, with one torch thread, the resumed run is then identical to the
uninterrupted one (tested: the same evaluation rows, the same parameters). What is not restored:
wall-clock times (the resumed run's are the interrupted run's plus its own), and, on GPU, the bitwise
order of non-deterministic CUDA kernels.

Layout of ``checkpoint_dir``: one folder ``step_<num_timesteps>`` per checkpoint (``model.zip``,
``replay_buffer.pkl``, ``state.pkl``), written under a temporary name and renamed when complete, and
the file ``latest`` naming the newest complete one (replaced atomically); older folders are deleted.
A run killed at any moment therefore resumes from its newest complete checkpoint.
"""

from __future__ import annotations

import os
import pickle
import random
import shutil
import time
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import unwrap_wrapper
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.save_util import load_from_zip_file, recursive_getattr
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize

from sb3_qtopt.common.checks import check_int

LATEST = "latest"
STATE_FORMAT = 1

#: Attributes of an ``OffPolicyAlgorithm`` that change while it learns and that ``learn()`` would reset:
#: counters, the schedules' progress, the last observation, the episode statistics (and, where the
#: algorithm has them, the epsilon-greedy rate and the action noise).
RUNTIME_ATTRS = (
    "num_timesteps",
    "_n_updates",
    "_episode_num",
    "_current_progress_remaining",
    "_last_obs",
    "_last_original_obs",
    "_last_episode_starts",
    "ep_info_buffer",
    "ep_success_buffer",
    "exploration_rate",
    "action_noise",
)


def latest_checkpoint(checkpoint_dir: str) -> str | None:
    """The newest complete checkpoint folder in ``checkpoint_dir``, or None if there is none."""
    try:
        with open(os.path.join(checkpoint_dir, LATEST)) as file:
            name = file.read().strip()
    except FileNotFoundError:
        return None
    path = os.path.join(checkpoint_dir, name)
    if not os.path.isfile(os.path.join(path, "state.pkl")):
        warnings.warn(f"{checkpoint_dir}/{LATEST} names {name!r}, which is incomplete or missing: starting from scratch")
        return None
    return path


def _fsync(path: str) -> None:
    """Flush a file (or a folder's entries) to disk: a checkpoint named by ``latest`` must be complete."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _callbacks(callback: BaseCallback | None) -> Iterator[BaseCallback]:
    """The callbacks of a (nested) ``CallbackList``, depth first."""
    if isinstance(callback, CallbackList):
        for child in callback.callbacks:
            yield from _callbacks(child)
    elif callback is not None:
        yield callback


def _rng_state(model: BaseAlgorithm) -> dict[str, Any]:
    state: dict[str, Any] = {
        "torch": th.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - SB3 draws from numpy's global RNG
        "python": random.getstate(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }
    if th.cuda.is_available():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def _set_rng_state(model: BaseAlgorithm, state: dict[str, Any]) -> None:
    th.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    random.setstate(state["python"])
    model.action_space.np_random.bit_generator.state = state["action_space"]
    if "cuda" in state and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])


def _dummy_vec_env(model: BaseAlgorithm) -> DummyVecEnv:
    venv: VecEnv | None = model.get_env()
    while isinstance(venv, VecEnvWrapper):
        if isinstance(venv, VecNormalize):
            # Its running statistics would need saving too; not needed by this package's protocols
            raise ValueError("TrialCheckpointCallback does not support VecNormalize")
        venv = venv.venv
    if not isinstance(venv, DummyVecEnv):
        # A SubprocVecEnv's envs live in other processes, out of reach of an exact snapshot
        raise ValueError(f"TrialCheckpointCallback needs a DummyVecEnv (n_envs in one process), got {type(venv).__name__}")
    return venv


def _monitor(env: Any) -> Monitor | None:
    monitor = unwrap_wrapper(env, Monitor)
    return monitor if isinstance(monitor, Monitor) else None


def _env_state(venv: DummyVecEnv) -> list[dict[str, Any]]:
    """Each env with all its wrappers, pickled whole, plus the content of its Monitor CSV."""
    states = []
    for env in venv.envs:
        monitor = _monitor(env)
        writer = monitor.results_writer if monitor is not None else None
        monitor_csv = None
        if monitor is not None and writer is not None:
            writer.file_handler.flush()
            with open(writer.file_handler.name, "rb") as file:
                monitor_csv = file.read()
            monitor.results_writer = None  # an open file does not pickle
        try:
            blob = pickle.dumps(env)
        finally:
            if monitor is not None:
                monitor.results_writer = writer
        states.append({"env": blob, "monitor_csv": monitor_csv})
    return states


def _set_env_state(venv: DummyVecEnv, states: list[dict[str, Any]]) -> None:
    if len(states) != len(venv.envs):
        raise ValueError(f"The checkpoint has {len(states)} envs, the run {len(venv.envs)}")
    for index, state in enumerate(states):
        old = venv.envs[index]
        old_monitor = _monitor(old)
        writer = old_monitor.results_writer if old_monitor is not None else None
        env = pickle.loads(state["env"])
        monitor = _monitor(env)
        if monitor is not None:
            # Keep this run's CSV file, with the rows of the interrupted run up to the checkpoint
            monitor.results_writer = writer
            if writer is not None and state["monitor_csv"] is not None:
                writer.file_handler.seek(0)
                writer.file_handler.truncate()
                writer.file_handler.write(state["monitor_csv"].decode())
                writer.file_handler.flush()
        venv.envs[index] = env
        if old_monitor is not None:
            old_monitor.results_writer = None  # the file now belongs to the restored env
        old.close()


class TrialCheckpointCallback(BaseCallback):
    """
    Save everything a run needs to resume exactly every ``save_freq`` steps, and resume from it.

    If ``checkpoint_dir`` holds a checkpoint when ``learn()`` starts, the run continues from it (the
    model must be built as the interrupted one was, on the same env); otherwise it starts from scratch.
    See the module docstring for what is saved and how exact the resumed run is.

    :param checkpoint_dir: Folder of this run's checkpoints (created if needed). Checkpoints hold the
        replay buffer and are large: keep it out of version control.
    :param save_freq: Save at the first rollout start at which ``num_timesteps`` reaches a multiple of it
    :param keep: How many complete checkpoints to keep (the newest ones)
    :param run_id: Name of the run (the sweep passes its study and trial key): a checkpoint written under
        another name is refused, so a folder shared by mistake cannot resume the wrong run
    :param verbose: 1 prints a line per save and restore
    """

    def __init__(
        self, checkpoint_dir: str, save_freq: int = 2500, keep: int = 1, run_id: str | None = None, verbose: int = 1
    ) -> None:
        super().__init__(verbose=verbose)
        if not isinstance(checkpoint_dir, (str, os.PathLike)) or not str(checkpoint_dir):
            raise ValueError(f"checkpoint_dir must be a folder path, got {checkpoint_dir!r}")
        self.checkpoint_dir = str(checkpoint_dir)
        self.save_freq = check_int("save_freq", save_freq, 1)
        self.keep = check_int("keep", keep, 1)
        self.run_id = run_id
        self._next_save = 0
        self._stateful: list[BaseCallback] = []
        #: ``num_timesteps`` of the checkpoint this run resumed from (None: started from scratch)
        self.resumed_from: int | None = None

    # ------------------------------------------------------------------ callback hooks
    def _init_callback(self) -> None:
        _dummy_vec_env(self.model)  # fail now, not at the first checkpoint
        os.makedirs(self.checkpoint_dir, exist_ok=True)

    def _on_training_start(self) -> None:
        # learn()'s own callback (a CallbackList of this and its siblings) is among its locals
        siblings = _callbacks(self.locals.get("callback"))
        self._stateful = [cb for cb in siblings if cb is not self and hasattr(cb, "get_checkpoint_state")]
        path = latest_checkpoint(self.checkpoint_dir)
        if path is not None:
            self.restore(path)
        self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next_save:
            self.save()
            self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_step(self) -> bool:
        return True

    # --------------------------------------------------------------------- save / restore
    def _state_key(self, index: int, callback: BaseCallback) -> str:
        return f"{index}:{type(callback).__name__}"

    def save(self) -> str:
        """Write a checkpoint of the run as it is now; return its folder."""
        model = self.model
        start = time.time()
        name = f"step_{model.num_timesteps:012d}"
        final = os.path.join(self.checkpoint_dir, name)
        tmp = f"{final}.tmp{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        os.makedirs(tmp)
        model.save(os.path.join(tmp, "model.zip"))
        if getattr(model, "replay_buffer", None) is not None:
            model.save_replay_buffer(os.path.join(tmp, "replay_buffer.pkl"))  # type: ignore[attr-defined]
        state = {
            "format": STATE_FORMAT,
            "algo": type(model).__name__,
            "run_id": self.run_id,
            "runtime": {attr: getattr(model, attr) for attr in RUNTIME_ATTRS if hasattr(model, attr)},
            "rng": _rng_state(model),
            "envs": _env_state(_dummy_vec_env(model)),
            "callbacks": {
                self._state_key(i, cb): cb.get_checkpoint_state()  # type: ignore[attr-defined]
                for i, cb in enumerate(self._stateful)
            },
        }
        with open(os.path.join(tmp, "state.pkl"), "wb") as file:
            pickle.dump(state, file, protocol=pickle.HIGHEST_PROTOCOL)
        for entry in os.listdir(tmp):
            _fsync(os.path.join(tmp, entry))
        _fsync(tmp)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        _fsync(self.checkpoint_dir)
        pointer = os.path.join(self.checkpoint_dir, f".{LATEST}.{os.getpid()}")
        with open(pointer, "w") as file:
            file.write(name + "\n")
            file.flush()
            os.fsync(file.fileno())
        os.replace(pointer, os.path.join(self.checkpoint_dir, LATEST))
        entries = os.listdir(self.checkpoint_dir)
        complete = sorted(entry for entry in entries if entry.startswith("step_") and ".tmp" not in entry)
        leftovers = [entry for entry in entries if ".tmp" in entry and entry != os.path.basename(tmp)]  # killed saves
        for old in complete[: -self.keep] + leftovers:
            shutil.rmtree(os.path.join(self.checkpoint_dir, old), ignore_errors=True)
        if self.verbose >= 1:
            print(f"[checkpoint] step {model.num_timesteps}: saved {final} in {time.time() - start:.1f} s", flush=True)
        return final

    def restore(self, path: str) -> None:
        """Overwrite the run's state with the checkpoint in folder ``path``."""
        model = self.model
        with open(os.path.join(path, "state.pkl"), "rb") as file:
            state = pickle.load(file)
        if state.get("run_id") != self.run_id:
            raise ValueError(f"Checkpoint {path} belongs to run {state.get('run_id')!r}, not to {self.run_id!r}")
        if state.get("format") != STATE_FORMAT or state.get("algo") != type(model).__name__:
            raise ValueError(
                f"Checkpoint {path} was written by {state.get('algo')!r} (format {state.get('format')!r}); "
                f"this run is {type(model).__name__!r} (format {STATE_FORMAT})"
            )
        _, params, pytorch_variables = load_from_zip_file(os.path.join(path, "model.zip"), device=model.device)
        model.set_parameters(params, exact_match=True, device=model.device)
        # set_parameters loads state dicts only; tensors such as SAC's log_ent_coef are copied in place
        # so that their optimizer keeps referencing them
        for name, value in (pytorch_variables or {}).items():
            recursive_getattr(model, name).data.copy_(value.data)
        buffer_path = os.path.join(path, "replay_buffer.pkl")
        if os.path.exists(buffer_path):
            model.load_replay_buffer(buffer_path)  # type: ignore[attr-defined]
        for attr, value in state["runtime"].items():
            setattr(model, attr, value)
        # fps in the logs counts from here
        model._num_timesteps_at_start = model.num_timesteps
        _set_env_state(_dummy_vec_env(model), state["envs"])
        for i, callback in enumerate(self._stateful):
            key = self._state_key(i, callback)
            if key not in state["callbacks"]:
                raise ValueError(f"Checkpoint {path} has no state for callback {key}; it has {sorted(state['callbacks'])}")
            callback.set_checkpoint_state(state["callbacks"][key])  # type: ignore[attr-defined]
        # Last, so that nothing above draws from the restored generators
        _set_rng_state(model, state["rng"])
        self.resumed_from = int(model.num_timesteps)
        if self.verbose >= 1:
            print(f"[checkpoint] resumed from {path} at step {model.num_timesteps}", flush=True)
