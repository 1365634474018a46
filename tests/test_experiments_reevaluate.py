"""reevaluate: the reference policies run again on the runs' own level and landscapes, cached per policy."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from excavation_env.policies import evaluate_excavation
from sb3_qtopt.experiments import reevaluate
from sb3_qtopt.experiments.runs import Run

KWARGS: dict[str, Any] = {"image_size": (36, 44)}


def test_reference_policies_run_on_the_level_of_the_env_id(tmp_path: Path) -> None:
    cache = tmp_path / "references.json"
    order = reevaluate.reference_policies(KWARGS, 2, 5, str(cache), env_id="ExcavationOrder-v0", policies=("scripted",))
    plain = reevaluate.reference_policies(KWARGS, 2, 5, str(cache), policies=("scripted",))
    on_trenches = evaluate_excavation("scripted", n_episodes=2, seed=5, pile_shape="trenches", **KWARGS)
    assert order["scripted"]["mean_return"] == on_trenches["mean_return"]
    assert plain["scripted"]["mean_return"] == evaluate_excavation("scripted", n_episodes=2, seed=5, **KWARGS)["mean_return"]
    assert order["scripted"]["mean_return"] != plain["scripted"]["mean_return"]
    assert len(json.loads(cache.read_text())) == 2  # one cache entry per level


def test_reference_policies_evaluate_only_what_the_cache_lacks(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache = str(tmp_path / "references.json")
    first = reevaluate.reference_policies(KWARGS, 2, 5, cache, policies=("random",))
    evaluated: list[object] = []

    def recording(policy: object, **kwargs: object) -> dict:
        evaluated.append(policy)
        return evaluate_excavation(policy, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr("excavation_env.policies.evaluate_excavation", recording)
    both = reevaluate.reference_policies(KWARGS, 2, 5, cache, policies=("random", "scripted"))
    assert evaluated == ["scripted"] and both["random"] == first["random"]
    with_episodes = reevaluate.reference_policies(KWARGS, 2, 5, cache, episodes=True, policies=("random",))
    assert evaluated == ["scripted", "random"] and len(with_episodes["random"]["episodes"]) == 2
    with pytest.raises(ValueError, match="'plan'"):
        reevaluate.reference_policies(KWARGS, 2, 5, cache, policies=("plan",))


def test_a_cached_planner_result_is_reused_only_with_the_same_settings(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache = tmp_path / "references.json"
    evaluated: list[object] = []

    def recording(policy: object, **kwargs: object) -> dict:  # the planner itself takes seconds per episode
        evaluated.append(policy)
        return {"mean_return": float(len(evaluated))}

    monkeypatch.setattr("excavation_env.policies.evaluate_excavation", recording)
    first = reevaluate.reference_policies(KWARGS, 1, 5, str(cache), policies=(reevaluate.PLANNER,))
    again = reevaluate.reference_policies(KWARGS, 1, 5, str(cache), policies=(reevaluate.PLANNER,))
    assert len(evaluated) == 1 and again == first
    assert first[reevaluate.PLANNER]["settings"]["n_samples"] == "48"
    # the same cache, written by a planner with other defaults
    stored = json.loads(cache.read_text())
    for entry in stored.values():
        entry[reevaluate.PLANNER]["settings"]["n_samples"] = "16"
    cache.write_text(json.dumps(stored))
    changed = reevaluate.reference_policies(KWARGS, 1, 5, str(cache), policies=(reevaluate.PLANNER,))
    assert len(evaluated) == 2 and changed[reevaluate.PLANNER]["mean_return"] == 2.0


class _StubModel:
    """A saved model's stand-in: ``predict`` maps an observation to an action with ``policy``."""

    def __init__(self, policy: Callable[[np.ndarray], list[float]]) -> None:
        self.policy = policy
        self.deterministic: list[bool] = []

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, None]:
        self.deterministic.append(deterministic)
        return np.asarray(self.policy(observation), dtype=np.float32), None


def _runs_with_stub_models(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, policy: Callable[[np.ndarray], list[float]]
) -> tuple[list[Run], list[tuple[str, str | None]], _StubModel]:
    """A complete run with a (fake, empty) model file, plus a partial run with one and a complete run
    without one, which action_diagnostics must both skip; load_model returns a stub and records its calls."""
    runs = []
    for method, seed, status, with_model in (
        ("td3", 0, "complete", True),
        ("sac", 1, "partial", True),
        ("qtopt", 2, "complete", False),
    ):
        folder = tmp_path / method / f"seed{seed}"
        folder.mkdir(parents=True)
        if with_model:
            (folder / "model.zip").write_bytes(b"")
        runs.append(Run(method, seed, status, 0, str(folder)))
    loaded: list[tuple[str, str | None]] = []
    model = _StubModel(policy)

    def load_model(path: str, algo: str | None = None) -> _StubModel:
        loaded.append((path, algo))
        return model

    monkeypatch.setattr("sb3_qtopt.experiments.qmap.load_model", load_model)
    return runs, loaded, model


def test_action_diagnostics_of_a_policy_saturated_in_two_of_three_components(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs, loaded, model = _runs_with_stub_models(tmp_path, monkeypatch, lambda obs: [1.0, -1.0, 0.3])
    table = reevaluate.action_diagnostics(runs, KWARGS, n_states=3, eval_seed=100)
    assert loaded == [(str(tmp_path / "td3" / "seed0" / "model.zip"), "td3")]  # the complete run with a model only
    assert model.deterministic == [True] * 3  # one deterministic action per state
    assert table[["method", "seed"]].to_dict("records") == [{"method": "td3", "seed": 0}]
    row = table.iloc[0]
    assert row["at_bounds"] == pytest.approx(2 / 3)
    assert row["action_std_over_states"] == 0.0  # the same action in every state, although the components differ
    assert row["first_action"] == np.array2string(np.array([1.0, -1.0, 0.3], dtype=np.float32), precision=2)


def test_action_diagnostics_of_a_policy_that_depends_on_the_state(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def policy(obs: np.ndarray) -> list[float]:
        # always just over the 0.99 bound, never at it (0.98), and at the bound in some states only
        total = int(obs.sum(dtype=np.int64))
        return [0.995, -0.98, -1.0 if total % 2 == 0 else (total - 41800) / 100]

    runs, _, _ = _runs_with_stub_models(tmp_path, monkeypatch, policy)
    n_states, eval_seed = 4, 100
    row = reevaluate.action_diagnostics(runs, KWARGS, n_states=n_states, eval_seed=eval_seed).iloc[0]
    # the same policy on the first evaluation landscapes, computed here
    env = gym.make("Excavation-v0", **KWARGS)
    actions = np.array([policy(env.reset(seed=eval_seed + i)[0]) for i in range(n_states)], dtype=np.float32)
    saturated_third = int((actions[:, 2] == -1.0).sum())
    assert 0 < saturated_third < n_states  # the third component is at the bound in some states, not all
    assert row["at_bounds"] == pytest.approx((n_states + saturated_third) / (3 * n_states))
    expected_std = np.mean([np.std(actions[:, j]) for j in range(3)])  # per component over the states, averaged
    assert expected_std > 0
    assert row["action_std_over_states"] == pytest.approx(expected_std, rel=1e-6)
