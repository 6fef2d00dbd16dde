"""`fleet eval --held-out` scores a model on exactly the episodes its `fleet train` held out, per
robot, and shows no noise-network rows for Patch-Grasp (which has no trained NMN)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from support.synthetic import make_dataset

REPO = Path(__file__).resolve().parents[2]


def _fleet(tmp_path: Path, *args: str) -> str:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO / "tests"), COLUMNS="200")
    result = subprocess.run(
        [sys.executable, "-m", "fleet", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result.stdout


@pytest.mark.slow
def test_eval_on_what_training_held_out_per_robot(tmp_path: Path) -> None:
    data = tmp_path / "data"
    make_dataset(data, n=300, seed=1)
    common = ["--folder", str(data), "--stage1-epochs", "1", "--stage2-epochs", "1", "--workers", "0"]
    trained = _fleet(tmp_path, "train", *common, "--out", "m", "--version", "rg", "--held-out-share", "0.3")
    held_out = int(re.search(r"(\d+) held out", trained).group(1))
    assert 60 < held_out < 120  # about 30% of 300
    # What training added to the ranking of the network it started from, on the same episodes.
    assert re.search(r"it started from, on the same held-out episodes: AUC \d\.\d{3}; new minus", trained)
    scored = _fleet(tmp_path, "eval", "m/rg.json", "--folder", str(data), "--held-out")
    assert f"{held_out} episodes" in scored and "held-out episodes" in scored
    per_robot = [int(n) for n in re.findall(r"│ r\d\s+│\s+(\d+)\s+│", scored)]
    assert len(per_robot) == 7 and sum(per_robot) == held_out
    assert "NMN r1" in scored
    _fleet(tmp_path, "train", *common, "--out", "m", "--version", "pg", "--patch-only")
    assert "NMN" not in _fleet(tmp_path, "eval", "m/pg.json", "--folder", str(data), "--held-out")
