"""Run trials serially, on a local process pool, or on a Dask distributed cluster.

All three return the results in the order of the specs, and a trial's result
depends only on its spec (see :mod:`.trials`), so the executor never changes
the numbers.  Work is shipped in small chunks to keep the overhead per trial low.

References: none (tooling); the trials are those of paper Section 6.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from nec_casadi.errors import InputError
from nec_casadi.studies.reproduce.progress import Progress
from nec_casadi.studies.reproduce.trials import TrialResult, TrialSpec, run_trials_serial

CHUNK = 8


def default_jobs() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _chunks(specs: list[TrialSpec], size: int) -> list[list[TrialSpec]]:
    return [specs[i:i + size] for i in range(0, len(specs), size)]


def run_serial(specs: list[TrialSpec], progress: Progress | None = None) -> list[TrialResult]:
    """In this process, one chunk at a time."""
    out: list[TrialResult] = []
    for chunk in _chunks(specs, CHUNK):
        out.extend(run_trials_serial(chunk))
        if progress:
            progress.update(len(chunk))
    return out


def run_pool(specs: list[TrialSpec], jobs: int, progress: Progress | None = None) -> list[TrialResult]:
    """On a ``concurrent.futures.ProcessPoolExecutor`` with ``jobs`` workers."""
    chunks = _chunks(specs, CHUNK)
    results: list[list[TrialResult] | None] = [None] * len(chunks)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run_trials_serial, c): i for i, c in enumerate(chunks)}
        for fut in as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            if progress:
                progress.update(len(chunks[i]))
    return [r for chunk in results for r in chunk]  # type: ignore[union-attr]


def dask_client(scheduler):
    """A ``dask.distributed.Client`` for an address (or a cluster object); one-line error if absent."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed, which is not installed "
            "(pip install 'nec-casadi[dask]' or pip install 'dask[distributed]')"
        ) from None
    try:
        return Client(scheduler, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"cannot connect to the Dask scheduler {scheduler!r}: {exc}") from None


def run_dask(specs: list[TrialSpec], scheduler, progress: Progress | None = None) -> list[TrialResult]:
    """On a Dask distributed cluster at ``scheduler`` (an address like tcp://host:8786, or a cluster)."""
    client = dask_client(scheduler)
    from dask.distributed import as_completed as dask_as_completed

    try:
        chunks = _chunks(specs, CHUNK)
        futures = client.map(run_trials_serial, chunks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[list[TrialResult] | None] = [None] * len(chunks)
        for fut in dask_as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            if progress:
                progress.update(len(chunks[i]))
    finally:
        client.close()
    return [r for chunk in results for r in chunk]  # type: ignore[union-attr]


def executor_name(n_specs: int, jobs: int | None, scheduler) -> str:
    """Which executor :func:`run_trials` uses: "dask", "serial" or "process_pool"."""
    if scheduler is not None:
        return "dask"
    jobs = default_jobs() if jobs is None else jobs
    return "serial" if jobs == 1 or n_specs <= CHUNK else "process_pool"


def run_trials(specs: list[TrialSpec], jobs: int | None = None, scheduler=None,
               progress: Progress | None = None) -> list[TrialResult]:
    """Run ``specs`` with the chosen executor; results in spec order.

    ``scheduler`` (Dask) wins over ``jobs``; ``jobs=1`` runs in this process;
    ``jobs=None`` uses all cores.
    """
    if scheduler is None and jobs is not None and jobs < 1:
        raise InputError(f"--jobs must be at least 1 (got {jobs})")
    kind = executor_name(len(specs), jobs, scheduler)
    if kind == "dask":
        return run_dask(specs, scheduler, progress)
    if kind == "serial":
        return run_serial(specs, progress)
    return run_pool(specs, jobs or default_jobs(), progress)

