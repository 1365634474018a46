"""reevaluate: the reference policies run again on the runs' own level and landscapes, cached per policy."""

from __future__ import annotations

import json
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
