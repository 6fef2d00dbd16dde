"""Jobs in worker processes: results in order, each on one thread, and a failing job named."""

from __future__ import annotations

import pytest
import torch

from fleet.experiments.workers import in_workers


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
