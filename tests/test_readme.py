"""The README's commands, in order, as a newcomer runs them (#26).

A copy of the repository's files runs the README's set-up command (``bash scripts/quickstart.sh``, which
makes a fresh ``.venv`` with the ``zoo`` extra only), then every other command of its ``bash`` blocks and its
Python example, in that venv. Where a command's comment says ``pip install ".[EXTRA]" first``, that is run
first, as a reader would. The only changes to the commands are smaller budgets, so that
the training takes a few hundred steps (:data:`QUICKSTART_BUDGET`, :data:`TRAIN_BUDGET`, :data:`PYTHON_BUDGET`).

The end-to-end test is slow (setting up the venv takes minutes and downloads torch): CI runs it,
``python -m pytest -m slow tests/test_readme.py``. ``README_TEST_VENV=/path/to/venv`` reuses a venv made
by ``scripts/quickstart.sh`` instead (extras get installed into it).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The budgets the test sets, and nothing else: scripts/quickstart.sh's STEPS / EVAL_FREQ (600 steps, of which
#: 100 learn, and 2 evaluations), arguments appended to `rl_zoo3.train` lines, the Python example's steps.
QUICKSTART_BUDGET = {"STEPS": "600", "EVAL_FREQ": "300"}
TRAIN_BUDGET = (
    '-n 200 --env-kwargs image_size:"(36, 44)" -params learning_starts:100 batch_size:16 buffer_size:200 cem_samples:16'
    " cem_elites:4"
)
PYTHON_BUDGET = ("total_timesteps=1_000", "total_timesteps=600")
#: README commands the test does not run: the test suite itself (CI's first step).
SKIP = ("bash scripts/test.sh",)


def readme_commands(text: str) -> list[str]:
    """The lines of the README's ``bash`` blocks, in order."""
    blocks = re.findall(r"^```bash\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)
    return [line for block in blocks for line in block.splitlines() if line.strip()]


def script(text: str) -> str:
    """A bash script that runs the README's commands in order, with the budgets and extras described above."""
    lines = ["set -euxo pipefail", f"export {' '.join(f'{k}={v}' for k, v in QUICKSTART_BUDGET.items())}"]
    installed: set[str] = set()
    python_done = False
    for line in readme_commands(text):
        command, _, comment = line.partition("  #")
        command = command.strip()
        if command in SKIP:
            continue
        for extra in re.findall(r'pip install "(\.\[[a-z,]+\])" first', comment):
            if extra not in installed:
                lines.append(f"python -m pip install -q {shlex.quote(extra)}")
                installed.add(extra)
        if command.startswith("python -m rl_zoo3.train"):
            command += " " + TRAIN_BUDGET
        lines.append(command)
        if command.startswith(". .venv/bin/activate") and not python_done:
            # the Python example, in the same venv (the README shows it before the Zoo commands)
            lines.append("python readme_example.py")
            python_done = True
    assert python_done, "the README activates no .venv"
    return "\n".join(lines) + "\n"


def python_example(text: str) -> str:
    block = re.search(r"^## Python\n.*?^```python\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)
    assert block is not None, "the README has no Python example"
    old, new = PYTHON_BUDGET
    assert old in block.group(1)
    return block.group(1).replace(old, new)


def test_script_runs_every_command_with_its_extras_first() -> None:
    text = (ROOT / "README.md").read_text()
    commands = [line.partition("  #")[0].strip() for line in readme_commands(text)]
    assert commands[0] == "bash scripts/quickstart.sh"
    lines = script(text).splitlines()
    for command in commands:
        if command not in SKIP:
            assert any(line.startswith(command) for line in lines), command
    # an extra is installed before the first command that needs it
    for i, line in enumerate(readme_commands(text)):
        for extra in re.findall(r'pip install "(\.\[[a-z,]+\])" first', line):
            install = lines.index(f"python -m pip install -q {shlex.quote(extra)}")
            assert install < next(j for j, run in enumerate(lines) if run.startswith(commands[i]))


@pytest.mark.slow
@pytest.mark.zoo
def test_the_readme_commands_work_in_order(tmp_path: Path) -> None:
    text = (ROOT / "README.md").read_text()
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    for name in filter(None, (f.decode() for f in files)):
        if (ROOT / name).is_file():
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_bytes((ROOT / name).read_bytes())
    if os.environ.get("README_TEST_VENV"):
        (tmp_path / ".venv").symlink_to(Path(os.environ["README_TEST_VENV"]).resolve())
    (tmp_path / "readme_example.py").write_text(python_example(text))
    (tmp_path / "readme.sh").write_text(script(text))
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "SB3_QTOPT_VENV")}
    env.update(MPLBACKEND="Agg", SDL_VIDEODRIVER="dummy", OMP_NUM_THREADS="1")
    result = subprocess.run(
        ["bash", "readme.sh"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800, check=False
    )
    assert result.returncode == 0, f"{result.stdout[-4000:]}\n{result.stderr[-6000:]}"
    run = tmp_path / "logs" / "quickstart" / "qtopt" / "Excavation-v0_1"
    assert len((run / "task_eval.csv").read_text().splitlines()) == 1 + 2  # the quickstart's 2 evaluations
    assert "Training and evaluation took" in result.stdout
    assert (tmp_path / "logs" / "qtopt" / "Excavation-v0_1" / "Excavation-v0.zip").is_file()  # the Zoo train line
    assert "Mean reward" in result.stdout  # enjoy
    assert list((run / "videos").glob("*.mp4"))  # record_video
    assert (tmp_path / "qtopt.gif").stat().st_size > 1000  # the animation
    assert list((tmp_path / "plots").glob("plot_train_*.png"))  # the headless plot
