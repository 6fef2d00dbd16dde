"""Independent jobs of an experiment spread over this machine's cores.

Training a model, or running a policy's live trials, is a job that one core does nearly as fast as
two: torch's second thread bought 1.2-1.6x here (bench/learner.py), physics none. So the
experiments run such jobs in worker processes, one per core, each computing on one thread. The
workers are forked: they start with the experiment's records, models and choosers as they are, and
only each job's result travels back (pickled).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from typing import TypeVar

import torch

T = TypeVar("T")

# What the forked workers run: set just before they are forked, so that they inherit it.
_JOBS: Sequence[Callable[[], object]] = ()


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


def _one_thread() -> None:
    torch.set_num_threads(1)


def _run(job: int) -> object:
    return _JOBS[job]()


def in_workers(
    jobs: Sequence[Callable[[], T]],
    *,
    workers: int | None = None,
    done: Callable[[int, T], None] | None = None,
) -> list[T]:
    """Each job's result, in the jobs' order. `workers`: processes (default one per core; 1 runs
    the jobs here, one after another). `done(i, result)` is called as each job's result comes
    back, in the jobs' order; give the longest jobs first, so that no worker is left with a long
    one at the end."""
    workers = min(workers or cores(), len(jobs))
    if workers <= 1:
        results = []
        for i, job in enumerate(jobs):
            results.append(job())
            if done:
                done(i, results[-1])
        return results
    global _JOBS
    _JOBS = jobs
    try:
        with multiprocessing.get_context("fork").Pool(workers, initializer=_one_thread) as pool:
            results = []
            for i, result in enumerate(pool.imap(_run, range(len(jobs)))):
                results.append(result)
                if done:
                    done(i, result)
            return results
    finally:
        _JOBS = ()
