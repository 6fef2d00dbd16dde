"""`torchrun --nproc_per_node=2` on the CPU trains the same model as one process: the same loss
curve (within tolerance) for the same seed and global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from support.synthetic import make_dataset

REPO = Path(__file__).resolve().parents[2]


def _train(tmp_path: Path, data: Path, name: str, launcher: list[str]) -> list[float]:
    out = tmp_path / name
    args = [
        "train",
        "--folder",
        str(data),
        "--out",
        str(out),
        "--version",
        name,
        "--stage1-epochs",
        "2",
        "--stage2-epochs",
        "2",
        "--batch-size",
        "32",
        "--no-turn",
        "--workers",
        "1",
        "--seed",
        "3",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO / "tests"))
    result = subprocess.run(
        [*launcher, *args], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    curves = json.loads((out / f"{name}.json").read_text())["dataset"]["curves"]
    return curves["stage1"] + curves["stage2"]


@pytest.mark.slow
def test_torchrun_on_two_processes_follows_the_single_process_loss_curve(tmp_path: Path) -> None:
    data = tmp_path / "data"
    make_dataset(data, n=256, seed=1)
    single = _train(tmp_path, data, "single", [sys.executable, "-m", "fleet"])
    torchrun = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "fleet",
    ]
    parallel = _train(tmp_path, data, "ddp", torchrun)
    assert len(single) == len(parallel) == 4
    # Not bit-equal: batch norm sees each rank's half batch, and robot dropout draws per rank.
    np.testing.assert_allclose(parallel, single, rtol=0.05, atol=0.01)
    assert parallel[-1] < parallel[0]  # it learnt something
