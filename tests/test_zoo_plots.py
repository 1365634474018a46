"""sb3_qtopt.zoo_plots: the Zoo's plot scripts save their figures, and all_plots lists only trained algorithms."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sb3_qtopt.zoo_plots import main

ENV = "Excavation-v0"


@pytest.fixture
def logs(tmp_path: Path) -> Path:
    """A Zoo log folder with one qtopt run: Monitor episodes and the Zoo's evaluations.npz."""
    run = tmp_path / "logs" / "qtopt" / f"{ENV}_1"
    run.mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = "\n".join(f"{r:.3f},20,{i * 0.5:.1f}" for i, r in enumerate(rng.uniform(0, 20, 60)))
    (run / "0.monitor.csv").write_text("#" + json.dumps({"t_start": 0.0, "env_id": ENV}) + "\nr,l,t\n" + rows + "\n")
    np.savez(
        run / "evaluations.npz",
        timesteps=np.array([100, 200, 300]),
        results=rng.uniform(0, 20, (3, 2)),
        ep_lengths=np.full((3, 2), 20),
    )
    return tmp_path / "logs"


def test_plot_train_writes_its_figure(logs: Path, tmp_path: Path) -> None:
    paths = main(["plot_train", "-a", "qtopt", "-e", ENV, "-f", str(logs), "-w", "10", "--save-dir", str(tmp_path / "out")])
    assert [p.name for p in paths] == ["plot_train_Training_Episodic_Reward.png"]
    assert paths[0].stat().st_size > 10_000


def test_all_plots_leaves_out_algorithms_without_runs(logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = main(["all_plots", "-a", "qtopt", "td3", "sac", "-e", ENV, "-f", str(logs), "--save-dir", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert "no runs of td3, sac with evaluations.npz" in out
    table = [line for line in out.splitlines() if line.startswith("|")]
    assert "QTOPT" in table[0] and "TD3" not in table[0] and "0.0 +/- 0.0" not in out
    assert [p.name for p in paths] == [f"all_plots_Results_{ENV}.png"]
    with pytest.raises(SystemExit, match="no runs of td3"):
        main(["all_plots", "-a", "td3", "-e", ENV, "-f", str(logs), "--save-dir", str(tmp_path / "out")])


def test_unknown_tool_is_refused() -> None:
    with pytest.raises(SystemExit, match="usage"):
        main(["plot_from_file"])


def test_a_run_without_the_zoo_evaluations_does_not_count(
    logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (logs / "sac" / f"{ENV}_1").mkdir(parents=True)  # e.g. trained with --eval-freq -1, as the quickstart
    main(["all_plots", "-a", "qtopt", "sac", "-e", ENV, "-f", str(logs), "--save-dir", str(tmp_path / "out")])
    assert "no runs of sac with evaluations.npz" in capsys.readouterr().out
