"""Jobs in worker processes: results in order, each on one thread, a failing job named, and as many
workers as the CPU quota allows."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from fleet.experiments.workers import cores, in_workers


def threads_and(value: int) -> tuple[int, int]:
    return torch.get_num_threads(), value


def fail() -> None:
    raise ValueError("no such robot")


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_in_the_jobs_order_computed_on_one_thread(workers: int) -> None:
    before = torch.get_num_threads()
    seen: list[int] = []
    jobs = [lambda k=k: threads_and(k * k) for k in range(5)]
    results = in_workers(jobs, workers=workers, done=lambda i, _: seen.append(i))
    assert results == [(1, 0), (1, 1), (1, 4), (1, 9), (1, 16)]
    assert seen == [0, 1, 2, 3, 4]
    assert torch.get_num_threads() == before  # run here, the caller's threads come back


def test_a_job_that_fails_in_a_worker_fails_the_call_and_says_which() -> None:
    with pytest.raises(ValueError, match="no such robot") as failed:
        in_workers([lambda: 1, fail, lambda: 3], workers=2)
    assert "job 2 of 3" in "".join(failed.value.__notes__)


@pytest.mark.parametrize(
    ("cpu_max", "quota_cores"),
    [("50000 100000", 1), ("100000 100000", 1), ("150000 100000", 2), ("max 100000", None), ("", None)],
)
def test_workers_stay_within_the_cpu_quota(tmp_path: Path, cpu_max: str, quota_cores: int | None) -> None:
    allowed = len(os.sched_getaffinity(0))
    path = tmp_path / "cpu.max"
    path.write_text(cpu_max + "\n")
    assert cores(path) == (allowed if quota_cores is None else min(allowed, quota_cores))
    assert cores(tmp_path / "absent") == allowed


AFTER_OPENCV_RAN_ON_THREADS = textwrap.dedent(
    """
    import cv2, numpy as np
    from fleet.experiments.workers import in_workers
    cv2.setNumThreads(2)
    image = np.zeros((1024, 1024, 3), np.uint8)
    for _ in range(3):
        for _ in range(20):
            cv2.resize(image, (512, 512), interpolation=cv2.INTER_AREA)
        assert in_workers([lambda: 1, lambda: 2], workers=2) == [1, 2]
    assert cv2.getNumThreads() == 2  # the caller's threads come back
    print("done")
    """
)


def test_workers_start_after_opencv_ran_on_threads_here() -> None:
    """Forked beside OpenCV's pool threads, a worker's first OpenCV call waited forever (seen in a
    paper-scale run's second seed). In a child process, so that a hang fails by its timeout."""
    ran = subprocess.run(
        [sys.executable, "-c", AFTER_OPENCV_RAN_ON_THREADS], capture_output=True, text=True, timeout=120
    )
    assert ran.returncode == 0 and ran.stdout.strip() == "done", ran.stderr
