"""plots: the headless plotting command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_qtopt.experiments import plots


def test_plots_command_writes_files_on_a_headless_machine(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "logs" / "qtopt" / "Excavation-v0_1"
    run.mkdir(parents=True)
    lengths = np.full(12, 20)
    monitor = pd.DataFrame({"r": np.linspace(1, 12, 12), "l": lengths, "t": np.arange(12.0)})
    (run / "0.monitor.csv").write_text('#{"t_start": 0.0, "env_id": "Excavation-v0"}\n' + monitor.to_csv(index=False))
    summary = pd.DataFrame(
        {"timesteps": [100, 200], "mean_return": [1.0, 2.0], "mean_task_progress": [0.1, 0.2], "success_rate": [0.0, 0.5]}
    )
    summary.to_csv(run / "task_eval.csv", index=False)
    out = tmp_path / "plots"
    argv = ["-a", "qtopt", "-e", "Excavation-v0", "-f", str(tmp_path / "logs"), "--out", str(out), "-w", "5"]
    assert plots.main(argv) == 0
    printed = capsys.readouterr().out.split()
    for name in ("train_reward_qtopt_Excavation-v0.png", "task_eval_qtopt_Excavation-v0.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG" and str(out / name) in printed
    import matplotlib

    assert matplotlib.get_backend().lower() == "agg"
    # the Zoo's curve is drawn (its rolling mean of 5 episodes: 8 points), and the success axis spans 0-100 %
    # also when every run's success is 0 (issue #26: an axis from -0.04 to 0.04 labelled [%])
    summary.assign(success_rate=0.0).to_csv(run / "task_eval.csv", index=False)
    figures: list = []
    original = plots._save

    def save(fig: object, path: str) -> None:
        figures.append(fig.axes)  # type: ignore[attr-defined]
        original(fig, path)

    monkeypatch.setattr(plots, "_save", save)
    assert plots.main(argv) == 0
    train_axes, eval_axes = figures
    assert len(train_axes[0].lines[0].get_xdata()) == 12 - 5 + 1
    assert eval_axes[2].get_ylim() == (-2.0, 102.0) and eval_axes[1].get_ylim() == (-2.0, 102.0)
    # fewer episodes than the window: no training curve, said so, and no empty file
    assert plots.main([*argv[:-1], "50"]) == 0
    assert "No training curve" in capsys.readouterr().out
    with pytest.raises(ValueError, match="No run folders"):
        plots.main(["-a", "td3", "-e", "Excavation-v0", "-f", str(tmp_path / "logs")])
