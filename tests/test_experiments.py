"""The paper's experiments as commands (issue 14, part 3): trained, scored, tabulated beside the
paper's numbers, and continued where they stopped."""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from hazebench.cli import main  # noqa: E402
from hazebench.experiments import EXPERIMENTS  # noqa: E402
from hazebench.leaderboard import read_leaderboard  # noqa: E402


def test_every_entry_names_a_registered_model_and_the_papers_row():
    from hazebench.leaderboard import reported_rows
    from hazebench.models import registered_models

    paper = {r["model"] for r in reported_rows("lee2020")}
    for name, spec in EXPERIMENTS.items():
        for entry in spec["entries"]:
            assert entry.model in registered_models(), (name, entry)
            assert entry.label in paper, f"{name}: {entry.label} has no row in protocols/reported/lee2020.toml"


@pytest.mark.slow  # three trainings
def test_table3_on_a_tiny_run(train_data, tmp_path):
    args = ["experiment", "table3", "--data", str(train_data), "--out", str(tmp_path / "exp"), "--variant", "small",
            "--epochs", "1", "--size", "32", "32", "--limit", "2"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    board = read_leaderboard(tmp_path / "exp" / "table3.csv")
    measured = board[board.source == "measured"].set_index("model")
    assert sorted(measured.index) == ["joint", "joint-baseline", "joint-no-consistency"]
    assert measured.loc["joint-baseline"].depth_rmse != measured.loc["joint-baseline"].depth_rmse  # NaN: no decoder D
    assert measured.loc["joint"].depth_rmse > 0
    md = (tmp_path / "exp" / "table3.md").read_text()
    assert "| joint-baseline | " in md and "| 0.8827 | 0.8203 | - |" in md  # the paper's Table III beside ours
    again = CliRunner().invoke(main, args)  # finished runs are kept, not redone
    assert again.exit_code == 0 and again.output.count("already scored") == 3, again.output
