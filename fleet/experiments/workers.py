"""Independent jobs of an experiment spread over this machine's cores.

Training a model, or running a policy's live trials, is a job that one core does nearly as fast as
two: torch's second thread bought 1.2-1.6x here (bench/learner.py), physics none. So the
experiments run such jobs in worker processes, one per core, each computing on one thread. The
workers are forked: they start with the experiment's records, models and choosers as they are, and
only each job's result travels back (pickled). Jobs run here instead (one worker) compute on one
thread too, so that a job's result does not depend on where it ran.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

import cv2
import torch

T = TypeVar("T")

# What the forked workers run: set just before they are forked, so that they inherit it.
_JOBS: Sequence[Callable[[], object]] = ()


# Where cgroup v2 states a container's CPU quota: "<quota> <period>" (microseconds), or "max ...".
CPU_MAX = Path("/sys/fs/cgroup/cpu.max")


def cores(cpu_max: Path = CPU_MAX) -> int:
    """The cores this process may use: those it may run on, fewer where a CPU quota allows less
    (a container given 2 CPUs on a 16-core host sees 16 in its affinity mask, and 16 workers there
    would share 2 cores' time)."""
    allowed = len(os.sched_getaffinity(0))
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max":
            allowed = min(allowed, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass  # no cgroup v2 quota to read: the affinity mask is all there is
    return allowed


def _one_thread() -> None:
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


@contextmanager
def _one_thread_here() -> Iterator[None]:
    torch_threads, cv2_threads = torch.get_num_threads(), cv2.getNumThreads()
    _one_thread()
    try:
        yield
    finally:
        torch.set_num_threads(torch_threads)
        cv2.setNumThreads(cv2_threads)


def _run(job: int) -> object:
    try:
        return _JOBS[job]()
    except Exception as e:
        e.add_note(f"in the experiment's job {job + 1} of {len(_JOBS)}, run in a worker process")
        raise


def in_workers(
    jobs: Sequence[Callable[[], T]],
    *,
    workers: int | None = None,
    done: Callable[[int, T], None] | None = None,
) -> list[T]:
    """Each job's result, in the jobs' order. `workers`: processes at most (default one per core;
    1 runs the jobs here, one after another). `done(i, result)` is called as each job's result
    comes back, in the jobs' order; give the longest jobs first, so that no worker is left with a
    long one at the end. A job's exception is raised here; a worker that dies (killed for memory,
    a crash in native code) raises BrokenProcessPool rather than leaving the run waiting."""
    workers = min(workers or cores(), len(jobs))
    results: list[T] = []
    if workers <= 1:
        with _one_thread_here():
            for i, job in enumerate(jobs):
                results.append(job())
                if done:
                    done(i, results[-1])
        return results
    global _JOBS
    _JOBS = jobs
    # Fork only while this process computes on one thread: OpenCV's pool threads, once they have
    # run, are stopped here first. Forked beside them, a worker's first OpenCV call (its thread
    # setting) waited forever on a lock that those threads, absent in the child, held.
    with _one_thread_here():
        pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("fork"), initializer=_one_thread
        )
        try:
            for i, result in enumerate(pool.map(_run, range(len(jobs)))):
                results.append(result)
                if done:
                    done(i, result)
            return results
        finally:
            # After a failure the jobs not yet started are dropped; those running finish first.
            pool.shutdown(wait=True, cancel_futures=True)
            _JOBS = ()
