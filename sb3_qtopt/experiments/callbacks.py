"""Evaluation callback that follows the paper's protocol (Section V-B, Fig. 6-11).

Configurable from an RL Zoo YAML file with keyword arguments only::

    Excavation-v0:
      callback:
        - sb3_qtopt.experiments.callbacks.TaskEvalCallback:
            eval_freq: 5000
            n_eval_episodes: 10
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import unwrap_wrapper
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecNormalize,
    VecTransposeImage,
    unwrap_vec_normalize,
)

from excavation_env.evaluation import SUMMARY_KEYS, Episode, episode_record, run_episodes, summarize
from sb3_qtopt.common.checks import check_int
from sb3_qtopt.experiments.values import critic_values

#: First reset seed of the periodic evaluation's episodes (``eval_seed``), of the Q states and of the final evaluation
EVAL_SEED, Q_SEED, FINAL_EVAL_SEED = 1_000_000, 2_000_000, 3_000_000
#: Columns of the summary CSV (one row per evaluation point).
SUMMARY_COLUMNS = (
    "timesteps",
    "wall_time_s",
    "cpu_time_s",
    "eval_time_total_s",
    *SUMMARY_KEYS,  # excavation_env.evaluation.summarize
    "n_q_states",
    "q_estimate",
    "q_min",
    "q1",
    "q_states_return",
    "q_states_discounted_return",
)
#: Columns of the per-episode CSV ("eval" episodes and "q_state" rollouts from the fixed initial states).
EPISODE_COLUMNS = (
    "timesteps",
    "kind",
    "episode",
    "seed",
    "return",
    "discounted_return",
    "task_progress",
    "is_success",
    "length",
    "q_estimate",
)


class TaskEvalCallback(BaseCallback):
    """Every ``eval_freq`` environment steps, evaluate the policy the way the paper does and log it.

    Each evaluation runs ``n_eval_episodes`` deterministic episodes (no exploration) on a separate
    evaluation env built from the training env's spec (id and kwargs, so the Zoo's ``--env-kwargs``
    carry over); episode ``i`` starts from ``reset(seed=eval_seed + i)`` so every evaluation, every
    method and the env's reference policies see the same landscapes. It records return,
    ``task_progress``, ``is_success`` and episode length from the final ``info`` of each episode.
    For the paper's Fig. 11 it also computes, on ``n_q_states`` fixed initial states
    (``reset(seed=q_seed + i)``), the Q-value the current critic assigns with the method's own action
    selection (see :mod:`sb3_qtopt.experiments.values`) and, when ``q_rollouts``, the return actually
    obtained by the deterministic policy from those same states.

    Evaluations happen at the first step where ``num_timesteps`` reaches a multiple of ``eval_freq``:
    exact in environment steps whatever ``n_envs`` is (SB3's ``EvalCallback`` counts calls, which is
    why the Zoo divides its ``eval_freq`` by ``n_envs``; this one needs no such division). One more
    evaluation runs at the end of training if the last one was not at the final step.

    Results go to the SB3 logger (``eval/...``) and are appended, one flushed row at a time, to
    ``<log_path>/<csv_name>`` (summary per evaluation point) and ``<log_path>/<episodes_csv_name>``
    (per episode), so a killed run loses nothing already evaluated.

    :param eval_freq: evaluate every this many environment steps (total over all envs).
    :param n_eval_episodes: deterministic evaluation episodes per evaluation (paper: 10).
    :param n_q_states: number of fixed initial states for the Q estimate (paper: 20); 0 disables it.
    :param q_rollouts: also run the deterministic policy from each of the ``n_q_states`` states and
        record the return actually obtained (undiscounted, and discounted with the model's ``gamma``).
    :param eval_seed: evaluation episode ``i`` starts from ``reset(seed=eval_seed + i)``, in every evaluation.
    :param q_seed: the Q-estimate states are the initial states of ``reset(seed=q_seed + i)``.
    :param deterministic: act deterministically during evaluation (the paper: without exploration).
    :param log_path: folder of the CSV files. ``None``: the training env's ``Monitor`` folder (the RL
        Zoo run folder ``logs/<algo>/<env>_<n>/`` when the envs are ``DummyVecEnv``), else the SB3
        logger's folder, else the current directory.
    :param csv_name: file name of the per-evaluation summary CSV.
    :param episodes_csv_name: file name of the per-episode CSV.
    :param env_id: build the evaluation env from this id instead of the training env's spec.
    :param env_kwargs: kwargs for the evaluation env; ``None``: those of the training env's spec.
    :param eval_at_start: also evaluate before the first training step (``num_timesteps == 0``).
    :param final_n_eval_episodes: at the end of training, also run this many deterministic episodes from
        ``reset(seed=final_eval_seed + i)``, landscapes that no intermediate evaluation uses (issue #10);
        their summary goes to ``final_csv_name``, the episodes to the episodes CSV as kind ``"final"``.
        0 (default) skips it.
    :param final_eval_seed: first seed of the final evaluation's episodes.
    :param final_csv_name: file name of the final evaluation's summary CSV.
    :param verbose: 1 prints one line per evaluation.

    The callback's schedule and the CSV rows written so far are part of the checkpoints of
    :class:`~sb3_qtopt.experiments.checkpoint.TrialCheckpointCallback` (``get_checkpoint_state`` /
    ``set_checkpoint_state``), so a resumed run writes every evaluation row exactly once.
    """

    def __init__(
        self,
        eval_freq: int = 5000,
        n_eval_episodes: int = 10,
        n_q_states: int = 20,
        q_rollouts: bool = True,
        eval_seed: int = EVAL_SEED,
        q_seed: int = Q_SEED,
        deterministic: bool = True,
        log_path: str | None = None,
        csv_name: str = "task_eval.csv",
        episodes_csv_name: str = "task_eval_episodes.csv",
        env_id: str | None = None,
        env_kwargs: dict[str, Any] | None = None,
        eval_at_start: bool = False,
        final_n_eval_episodes: int = 0,
        final_eval_seed: int = FINAL_EVAL_SEED,
        final_csv_name: str = "task_eval_final.csv",
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose=verbose)
        self.eval_freq = check_int("eval_freq", eval_freq, 1)
        self.n_eval_episodes = check_int("n_eval_episodes", n_eval_episodes, 1)
        self.n_q_states = check_int("n_q_states", n_q_states, 0)
        self.eval_seed = check_int("eval_seed", eval_seed, 0)
        self.q_seed = check_int("q_seed", q_seed, 0)
        self.final_n_eval_episodes = check_int("final_n_eval_episodes", final_n_eval_episodes, 0)
        self.final_eval_seed = check_int("final_eval_seed", final_eval_seed, 0)
        if env_kwargs is not None and not isinstance(env_kwargs, dict):
            raise ValueError(f"env_kwargs must be a dict or None, got {env_kwargs!r}")
        for name, value in (
            ("csv_name", csv_name),
            ("episodes_csv_name", episodes_csv_name),
            ("final_csv_name", final_csv_name),
        ):
            if not isinstance(value, str) or not value or os.sep in value:
                raise ValueError(f"{name} must be a plain file name, got {value!r}")
        self.q_rollouts = bool(q_rollouts)
        self.deterministic = bool(deterministic)
        self.log_path = log_path
        self.csv_name = csv_name
        self.episodes_csv_name = episodes_csv_name
        self.final_csv_name = final_csv_name
        self.env_id = env_id
        self.env_kwargs = env_kwargs
        self.eval_at_start = bool(eval_at_start)

        self.eval_env: gym.Env | None = None
        self._q_observations: np.ndarray | None = None
        self._next_eval = 0
        self._last_eval_timestep: int | None = None
        self._start_time = 0.0
        self._start_cpu_time = 0.0
        self._eval_time_total = 0.0
        self._final_done = False
        self.csv_path = ""
        self.episodes_csv_path = ""
        self.final_csv_path = ""
        #: Summary dicts of all evaluations of this run (also in the CSV).
        self.evaluations: list[dict[str, float]] = []

    # ------------------------------------------------------------------ setup
    def _make_env(self) -> gym.Env:
        if self.env_id is not None:
            return gym.make(self.env_id, **(self.env_kwargs or {}))
        spec = self.training_env.get_attr("spec", indices=[0])[0]
        if spec is None:
            raise ValueError("The training env has no spec: pass env_id (and env_kwargs) to TaskEvalCallback")
        kwargs = dict(spec.kwargs) if self.env_kwargs is None else dict(self.env_kwargs)
        return gym.make(spec.id, max_episode_steps=spec.max_episode_steps, **kwargs)

    def _default_log_path(self) -> str:
        venv: VecEnv = self.training_env
        while isinstance(venv, VecEnvWrapper):
            venv = venv.venv
        if isinstance(venv, DummyVecEnv):
            monitor = unwrap_wrapper(venv.envs[0], Monitor)
            writer = getattr(monitor, "results_writer", None)
            if writer is not None:
                return os.path.dirname(os.path.abspath(writer.file_handler.name))
        logger_dir = self.logger.get_dir() if self.logger is not None else None
        return logger_dir or os.getcwd()

    def _init_callback(self) -> None:
        from sb3_qtopt.experiments.trial import check_snapshot_imports

        check_snapshot_imports()  # a sweep's trial runs on its code snapshot, or not at all
        venv: VecEnv = self.training_env
        while isinstance(venv, VecEnvWrapper):
            if not isinstance(venv, (VecNormalize, VecTransposeImage)):
                # The eval env is rebuilt from the spec; other vec wrappers (frame stacking, ...) would be lost.
                raise ValueError(f"TaskEvalCallback cannot reproduce the training vec-env wrapper {type(venv).__name__}")
            venv = venv.venv
        if self.n_q_states > 0 and getattr(self.model, "critic", None) is None:
            # fail now, not at the first evaluation thousands of steps later
            raise ValueError(
                f"n_q_states > 0 needs a model with a critic; {type(self.model).__name__} has none (set n_q_states=0)"
            )
        self.eval_env = self._make_env()
        if self.n_q_states > 0:
            observations = [self.eval_env.reset(seed=self.q_seed + i)[0] for i in range(self.n_q_states)]
            if isinstance(observations[0], dict):
                self._q_observations = {key: np.stack([o[key] for o in observations]) for key in observations[0]}  # type: ignore[assignment]
            else:
                self._q_observations = np.stack(observations)

        log_path = self.log_path if self.log_path is not None else self._default_log_path()
        os.makedirs(log_path, exist_ok=True)
        self.csv_path = os.path.join(log_path, self.csv_name)
        self.episodes_csv_path = os.path.join(log_path, self.episodes_csv_name)
        self.final_csv_path = os.path.join(log_path, self.final_csv_name)
        self._start_time = time.time()
        self._start_cpu_time = time.process_time()
        self._eval_time_total = 0.0
        # Continue-training safe: the next evaluation is the next multiple of eval_freq. BaseCallback only
        # copies num_timesteps from the model in on_step, so read it here.
        self.num_timesteps = self.model.num_timesteps
        self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        if self.eval_at_start and self.num_timesteps == 0:
            self._evaluate()

    # --------------------------------------------------------------- helpers
    @staticmethod
    def _append(path: str, columns: Sequence[str], rows: list[dict[str, Any]]) -> None:
        new_file = not os.path.exists(path) or os.path.getsize(path) == 0
        with open(path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(columns))
            if new_file:
                writer.writeheader()
            writer.writerows(rows)
            file.flush()
            os.fsync(file.fileno())

    def _normalize(self, observation: Any) -> Any:
        vec_normalize = unwrap_vec_normalize(self.training_env)
        return observation if vec_normalize is None else vec_normalize.normalize_obs(observation)

    def _episodes(self, first_seed: int, n_episodes: int) -> list[Episode]:
        """Episodes of the policy from ``reset(seed=first_seed + i)`` on the evaluation env.

        The package's one evaluation loop (:func:`excavation_env.evaluation.run_episodes`, issue #11),
        the one the env's reference policies are evaluated with on the same landscapes: SB3's
        ``evaluate_policy`` cannot reset each episode with its own seed.
        """
        assert self.eval_env is not None
        return run_episodes(
            self.model,
            self.eval_env,
            range(first_seed, first_seed + n_episodes),
            deterministic=self.deterministic,
            gamma=float(getattr(self.model, "gamma", 1.0)),
            preprocess=self._normalize,
        )

    def _episode_rows(self, kind: str, episodes: list[Episode], q_estimates: Any = None) -> list[dict[str, Any]]:
        return [
            {
                "timesteps": self.num_timesteps,
                "kind": kind,
                "episode": i,
                **episode_record(episode),
                "q_estimate": "" if q_estimates is None else float(q_estimates[i]),
            }
            for i, episode in enumerate(episodes)
        ]

    # ------------------------------------------------------------- evaluation
    def _evaluate(self, final: bool = False) -> dict[str, float]:
        """One evaluation: the periodic one, or (``final``) the final one on its own landscapes."""
        assert self.eval_env is not None
        start = time.time()
        n_episodes, first_seed = (
            (self.final_n_eval_episodes, self.final_eval_seed) if final else (self.n_eval_episodes, self.eval_seed)
        )
        episodes = self._episodes(first_seed, n_episodes)
        episode_rows = self._episode_rows("final" if final else "eval", episodes)

        q = {"q_estimate": np.nan, "q_min": np.nan, "q1": np.nan}
        q_return, q_discounted = np.nan, np.nan
        if self._q_observations is not None and not final:
            values = critic_values(self.model, self._normalize(self._q_observations))
            q = {key: float(np.mean(values[key])) for key in q}
            if self.q_rollouts:
                q_episodes = self._episodes(self.q_seed, self.n_q_states)
                episode_rows += self._episode_rows("q_state", q_episodes, values["q_estimate"])
                q_return = float(np.mean([e.total_return for e in q_episodes]))
                q_discounted = float(np.mean([e.discounted_return for e in q_episodes]))

        self._eval_time_total += time.time() - start
        summary: dict[str, float] = {
            "timesteps": self.num_timesteps,
            "wall_time_s": time.time() - self._start_time,
            # CPU time of this process (all its threads): unlike wall-clock time, hardly changed by other
            # jobs sharing the machine
            "cpu_time_s": time.process_time() - self._start_cpu_time,
            "eval_time_total_s": self._eval_time_total,
            **summarize(episodes),
            "n_q_states": self.n_q_states,
            **q,
            "q_states_return": q_return,
            "q_states_discounted_return": q_discounted,
        }
        self._append(self.final_csv_path if final else self.csv_path, SUMMARY_COLUMNS, [summary])
        self._append(self.episodes_csv_path, EPISODE_COLUMNS, episode_rows)
        if final:
            self._final_done = True
            if self.verbose >= 1:
                print(
                    f"Final evaluation ({n_episodes} episodes, seeds {first_seed}+) at num_timesteps={self.num_timesteps}: "
                    f"return={summary['mean_return']:.2f} +/- {summary['std_return']:.2f}, "
                    f"task_progress={summary['mean_task_progress']:.3f}, success={summary['success_rate']:.2f}"
                )
            return summary
        self.evaluations.append(summary)
        self._last_eval_timestep = self.num_timesteps

        self.logger.record("eval/mean_reward", summary["mean_return"])
        self.logger.record("eval/mean_ep_length", summary["mean_ep_length"])
        self.logger.record("eval/task_progress", summary["mean_task_progress"])
        self.logger.record("eval/success_rate", summary["success_rate"])
        if self._q_observations is not None:
            self.logger.record("eval/q_initial", summary["q_estimate"])
            if self.q_rollouts:
                self.logger.record("eval/return_initial", q_return)
                self.logger.record("eval/discounted_return_initial", q_discounted)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)
        if self.verbose >= 1:
            # Q(s0) only where it is estimated (n_q_states > 0 and a critic-based model)
            q_part = f", Q(s0)={summary['q_estimate']:.2f}" if self._q_observations is not None else ""
            print(
                f"Eval num_timesteps={self.num_timesteps}: return={summary['mean_return']:.2f} "
                f"+/- {summary['std_return']:.2f}, task_progress={summary['mean_task_progress']:.3f}, "
                f"success={summary['success_rate']:.2f}{q_part}"
            )
        return summary

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_eval:
            self._evaluate()
            self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        return True

    def _on_training_end(self) -> None:
        if self.eval_env is None:
            return
        if self._last_eval_timestep != self.num_timesteps:
            self._evaluate()
        if self.final_n_eval_episodes > 0 and not self._final_done:
            self._evaluate(final=True)

    # ------------------------------------------------------------- checkpoints
    def _csv_paths(self) -> dict[str, str]:
        return {"summary": self.csv_path, "episodes": self.episodes_csv_path, "final": self.final_csv_path}

    def get_checkpoint_state(self) -> dict[str, Any]:
        """The evaluation schedule and the content of the CSV files written so far."""
        files = {}
        for key, path in self._csv_paths().items():
            if path and os.path.exists(path):
                with open(path, "rb") as file:
                    files[key] = file.read()
        return {
            "next_eval": self._next_eval,
            "last_eval_timestep": self._last_eval_timestep,
            "eval_time_total": self._eval_time_total,
            "elapsed": time.time() - self._start_time,
            "cpu_elapsed": time.process_time() - self._start_cpu_time,
            "evaluations": list(self.evaluations),
            "final_done": self._final_done,
            "files": files,
        }

    def set_checkpoint_state(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`get_checkpoint_state`: this run's CSV files get the rows written until then."""
        self._next_eval = int(state["next_eval"])
        self._last_eval_timestep = state["last_eval_timestep"]
        self._eval_time_total = float(state["eval_time_total"])
        self._start_time = time.time() - float(state["elapsed"])
        self._start_cpu_time = time.process_time() - float(state["cpu_elapsed"])
        self.evaluations = list(state["evaluations"])
        self._final_done = bool(state["final_done"])
        for key, path in self._csv_paths().items():
            content = state["files"].get(key)
            if content is None:
                if os.path.exists(path):
                    os.remove(path)  # written after the checkpoint
                continue
            with open(path, "wb") as file:
                file.write(content)
                file.flush()
                os.fsync(file.fileno())


def write_evaluations_npz(episodes_csv: str, path: str) -> str:
    """SB3's ``evaluations.npz`` (the format of :class:`stable_baselines3.common.callbacks.EvalCallback`) from
    the periodic evaluation episodes of a :class:`TaskEvalCallback` CSV, so that the RL Zoo's plots
    (``rl_zoo3.plots.all_plots``) and rliable's loaders read the run.

    Arrays: ``timesteps`` (n_evaluations,), ``results`` and ``ep_lengths`` (n_evaluations, n_eval_episodes)
    and ``successes`` (the same shape, booleans), as EvalCallback writes them.

    :param episodes_csv: the per-episode CSV (``task_eval_episodes.csv``).
    :param path: the ``.npz`` file to write.
    :return: ``path``.
    """
    import pandas as pd

    episodes = pd.read_csv(episodes_csv)
    evals = episodes[episodes.kind == "eval"].sort_values(["timesteps", "episode"], kind="stable")
    groups = [rows for _, rows in evals.groupby("timesteps", sort=True)]
    if len({len(rows) for rows in groups}) > 1:
        raise ValueError(f"{episodes_csv}: evaluations with different numbers of episodes cannot form evaluations.npz")

    def stack(column: str, dtype: type) -> np.ndarray:
        return np.array([rows[column].to_numpy(dtype=dtype) for rows in groups]).reshape(len(groups), -1)

    np.savez(
        path,
        timesteps=np.array([int(rows.timesteps.iloc[0]) for rows in groups], dtype=np.int64),
        results=stack("return", float),
        ep_lengths=stack("length", int),
        successes=stack("is_success", float) > 0.5,  # NaN (no success reported) is False
    )
    return path
