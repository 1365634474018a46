"""Input checks (``sb3_qtopt.common.checks``) and the errors QtOpt gives with them (issue #26 item 5)."""

import re

import numpy as np
import pytest

from sb3_qtopt import QtOpt
from sb3_qtopt.common.checks import check_learning_rate, check_name

TINY = dict(buffer_size=100, learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[8], cem=dict(samples=8, elites=2)))


VALID_POLICIES = r"valid names: \['MlpPolicy', 'CnnPolicy', 'MultiInputPolicy'\]"


@pytest.mark.parametrize("bad", [True, False, -1e-3, float("nan"), float("inf"), "3e-4", None, [3e-4]])
def test_check_learning_rate_rejects(bad):
    message = r"learning_rate must be a number >= 0 or a schedule .*, got " + re.escape(repr(bad))
    with pytest.raises(ValueError, match=message):
        check_learning_rate(bad)


@pytest.mark.parametrize("good", [3e-4, 1, 0.0, np.float32(1e-3), np.int64(1), lambda progress: 1e-3 * progress])
def test_check_learning_rate_accepts(good):
    check_learning_rate(good)


def test_check_name_suggests_the_closest_valid_name():
    valid = ["MlpPolicy", "CnnPolicy", "MultiInputPolicy"]
    check_name("policy", "CnnPolicy", valid)
    for typo in ("CNNPolicy", "cnnpolicy", "CnnPolicyy"):
        with pytest.raises(
            ValueError, match=rf"policy '{typo}' unknown \(did you mean 'CnnPolicy'\?\); valid names: \[.MlpPolicy"
        ):
            check_name("policy", typo, valid)
    with pytest.raises(ValueError, match=r"policy 'Transformer' unknown; " + VALID_POLICIES):
        check_name("policy", "Transformer", valid)
    with pytest.raises(ValueError, match=r"policy 3 unknown; valid names"):
        check_name("policy", 3, valid)


def test_qtopt_names_the_valid_policies():
    with pytest.raises(
        ValueError,
        match=r"policy 'CNNPolicy' unknown \(did you mean 'CnnPolicy'\?\); " + VALID_POLICIES,
    ):
        QtOpt("CNNPolicy", "Pendulum-v1", **TINY)


def test_qtopt_rejects_a_bool_learning_rate(tmp_path):
    with pytest.raises(ValueError, match=r"learning_rate must be a number >= 0 or a schedule .*, got True"):
        QtOpt("MlpPolicy", "Pendulum-v1", learning_rate=True, **TINY)
    model = QtOpt("MlpPolicy", "Pendulum-v1", learning_rate=lambda progress: 1e-3 * progress, **TINY)
    model.save(tmp_path / "model.zip")
    # load(**kwargs) sets the attribute without __init__: the same check
    with pytest.raises(ValueError, match="learning_rate must be a number >= 0"):
        QtOpt.load(tmp_path / "model.zip", learning_rate=True)
    assert QtOpt.load(tmp_path / "model.zip", learning_rate=5e-4).learning_rate == 5e-4
    # the RL Zoo's enjoy / record_video load with learning_rate=0.0
    assert QtOpt.load(tmp_path / "model.zip", custom_objects={"learning_rate": 0.0}).learning_rate == 0.0
