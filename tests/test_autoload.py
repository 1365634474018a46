"""The start-up hook (sb3_qtopt.pth -> _sb3_qtopt_autoload): cheap when unused, active when needed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("torch", "gymnasium", "stable_baselines3", "rl_zoo3", "sb3_qtopt", "excavation_env", "numpy")


def run_python(code: str, tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    # Run outside the repository so that the installed package (and its .pth) is what gets imported.
    full_env = {**os.environ, **env}
    return subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=full_env, capture_output=True, text=True, timeout=300, check=False
    )


def test_hook_is_installed_and_imports_nothing_heavy(tmp_path: Path) -> None:
    result = run_python(
        "import sys, json; print(json.dumps(['_sb3_qtopt_autoload' in sys.modules, sorted(sys.modules)]))", tmp_path
    )
    assert result.returncode == 0, result.stderr
    hook_loaded, modules = json.loads(result.stdout)
    assert hook_loaded, "sb3_qtopt.pth was not processed: is the package installed (pip install .)?"
    assert not [name for name in modules if name.split(".")[0] in HEAVY]
    # importlib.abc drags in importlib.resources, tempfile, typing: the hook must stay clear of them.
    assert "tempfile" not in modules


def test_gymnasium_import_registers_excavation(tmp_path: Path) -> None:
    result = run_python("import gymnasium as gym; env = gym.make('Excavation-v0'); print(env.observation_space)", tmp_path)
    assert result.returncode == 0, result.stderr
    assert "(1, 65, 84)" in result.stdout


def test_disabled_by_environment_variable(tmp_path: Path) -> None:
    result = run_python("import gymnasium as gym; print('Excavation-v0' in gym.registry)", tmp_path, SB3_QTOPT_NO_AUTOLOAD="1")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


def test_does_nothing_without_rl_zoo3(tmp_path: Path) -> None:
    # Simulate an environment without rl_zoo3: the import fails as usual and the hook stays silent.
    code = (
        "import sys; sys.modules['rl_zoo3'] = None\n"
        "try:\n    import rl_zoo3\nexcept ImportError:\n    print('no rl_zoo3')\n"
        "import gymnasium as gym; print('Excavation-v0' in gym.registry)"
    )
    result = run_python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["no", "rl_zoo3", "True"]
    assert result.stderr == ""


@pytest.mark.zoo
def test_rl_zoo3_import_registers_qtopt_sampler_and_hyperparams(tmp_path: Path) -> None:
    code = (
        "import json, rl_zoo3, rl_zoo3.hyperparams_opt as opt, rl_zoo3.exp_manager as em\n"
        "from sb3_qtopt import QtOpt\n"
        "from sb3_qtopt.zoo import config_for\n"
        "print(json.dumps([rl_zoo3.ALGOS['qtopt'] is QtOpt, 'qtopt' in opt.HYPERPARAMS_SAMPLER,\n"
        "  'qtopt' in opt.HYPERPARAMS_CONVERTER, config_for('td3', 'Excavation-v0'), config_for('td3', 'Pendulum-v1')]))"
    )
    result = run_python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    is_qtopt, has_sampler, has_converter, td3_excavation, td3_pendulum = json.loads(result.stdout)
    assert is_qtopt and has_sampler and has_converter
    assert Path(td3_excavation).name == "td3.yml"
    assert "Excavation-v0:" in Path(td3_excavation).read_text()
    # The Zoo's own td3.yml stays in charge of environments this package does not list.
    assert td3_pendulum is None


def test_gymnasium_import_stays_light(tmp_path: Path) -> None:
    # Registering Excavation-v0 must not drag torch / SB3 into every `import gymnasium`
    # (SubprocVecEnv workers and other RL libraries pay for it otherwise).
    result = run_python(
        "import sys, gymnasium; print(sorted(m for m in ('torch', 'stable_baselines3', 'sb3_qtopt') if m in sys.modules))",
        tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
