"""reevaluate: the reference policies run again on the runs' own level and landscapes, cached per policy."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from excavation_env.policies import evaluate_excavation
from sb3_qtopt.experiments import reevaluate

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


def test_env_episodes_differ_tells_a_refactoring_from_a_changed_env(tmp_path: Path) -> None:
    import excavation_env

    code = tmp_path / "code"
    assert reevaluate.env_episodes_differ(str(code), "Excavation-v0", KWARGS) is None  # only the fingerprint here
    package = Path(excavation_env.__file__).parent
    shutil.copytree(package, code / "excavation_env", ignore=shutil.ignore_patterns("__pycache__"))
    assert reevaluate.env_episodes_differ(str(code), "Excavation-v0", KWARGS, seeds=(0, 1)) == []
    # a snapshot whose reward was one higher per step: every episode differs
    with open(code / "excavation_env" / "excavation.py", "a") as file:
        file.write(
            "\n_step = ExcavationEnv.step\n"
            "def _shifted(self, action):\n"
            "    obs, reward, terminated, truncated, info = _step(self, action)\n"
            "    return obs, reward + 1.0, terminated, truncated, info\n"
            "ExcavationEnv.step = _shifted\n"
        )
    differ = reevaluate.env_episodes_differ(str(code), "Excavation-v0", KWARGS, seeds=(0, 1))
    assert differ == ["seed 0, min_fill=0", "seed 0, runs", "seed 1, min_fill=0", "seed 1, runs"]
