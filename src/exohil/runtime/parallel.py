"""Run independent tasks in parallel: local processes or a Ray cluster, same results.

:func:`map_tasks` is the one place where exohil fans work out (the translator benchmark's
folds x models, the HIL benchmark's wearers x seeds x methods). The result list is always in
the order of ``items``, whatever the backend and whatever order the tasks finish in, so a seeded
computation gives the same numbers on ``"local"`` and on ``"ray"``.

Functions sent to workers must be importable at module level (picklable) and must not rely on
state of the parent process: each task gets everything it needs through its item.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from exohil.errors import ParameterError

BACKENDS: tuple[str, ...] = ("local", "ray")

__all__ = ["BACKENDS", "check_backend", "default_n_jobs", "map_tasks"]


def check_backend(backend: str) -> str:
    """Return ``backend`` if it is one of :data:`BACKENDS`, else raise :class:`ParameterError`."""
    if backend not in BACKENDS:
        raise ParameterError(f"unknown parallel backend {backend!r}; use one of "
                             f"{', '.join(BACKENDS)}")
    return backend


def default_n_jobs() -> int:
    """Number of CPUs this process may use (affinity-aware), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def map_tasks(fn: Callable[[Any], Any], items: Iterable[Any], backend: str = "local",
              n_jobs: int | None = None, address: str | None = None,
              progress: Callable[[int], None] | None = None) -> list[Any]:
    """Apply ``fn`` to every item, in parallel, and return the results in item order.

    Parameters
    ----------
    fn : callable
        A module-level function ``fn(item) -> result`` (it is pickled to the workers).
    items : iterable
        The work items; each must be picklable.
    backend : {"local", "ray"}
        ``"local"``: a :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn``
        start method (safe with torch/BLAS thread pools; ``n_jobs=1`` runs in this process,
        without any pool). ``"ray"``: one ``ray.remote`` task per item, on the Ray instance
        this process is already connected to, else on ``ray.init(address=address)`` (a new
        local instance when ``address`` is None); an instance started here is shut down
        before returning.
    n_jobs : int, optional
        Worker processes for ``"local"`` (default: CPUs available). For ``"ray"`` it caps the
        number of tasks in flight (default: no cap; Ray schedules by its own CPU count).
    address : str, optional
        Ray cluster address (``"auto"``, ``"ray://host:10001"``...), only for ``"ray"``.
    progress : callable, optional
        Called as ``progress(1)`` each time a task finishes (in completion order).

    Returns
    -------
    list
        ``[fn(item) for item in items]``, in the order of ``items``.

    Raises
    ------
    ParameterError
        Unknown backend, ``n_jobs < 1``, or ``address`` given with the local backend.
    ImportError
        ``backend="ray"`` and ray is not installed (``pip install exohil[ray]``).
    Exception
        The first exception raised by ``fn``, re-raised here (remaining tasks are cancelled).
    """
    check_backend(backend)
    items = list(items)
    if n_jobs is not None and (int(n_jobs) != n_jobs or n_jobs < 1):
        raise ParameterError(f"n_jobs must be a positive integer, got {n_jobs!r}")
    if address is not None and backend != "ray":
        raise ParameterError("address is only meaningful with backend='ray'")
    tick = progress if progress is not None else (lambda n=1: None)
    if not items:
        return []
    if backend == "ray":
        return _map_ray(fn, items, n_jobs, address, tick)
    return _map_local(fn, items, n_jobs, tick)


def _map_local(fn, items: Sequence[Any], n_jobs: int | None, tick) -> list[Any]:
    workers = min(len(items), n_jobs if n_jobs is not None else default_n_jobs())
    if workers <= 1:
        out = []
        for it in items:
            out.append(fn(it))
            tick(1)
        return out
    results: list[Any] = [None] * len(items)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(fn, it): k for k, it in enumerate(items)}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    results[futures[fut]] = fut.result()
                    tick(1)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise
    return results


def _call(fn, item):
    """Ray task body: a plain module-level function, so any picklable ``fn`` can be sent."""
    return fn(item)


def _map_ray(fn, items: Sequence[Any], n_jobs: int | None, address: str | None,
             tick) -> list[Any]:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("backend='ray' needs ray: pip install 'exohil[ray]'") from exc
    started_here = False
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False}
        if address is not None:
            kwargs = {"address": address, "log_to_driver": False}
        ray.init(**kwargs)
        started_here = True
    try:
        remote = ray.remote(num_cpus=1)(_call)
        cap = len(items) if n_jobs is None else int(n_jobs)
        results: list[Any] = [None] * len(items)
        index: dict[Any, int] = {}
        nxt = 0
        in_flight: list[Any] = []
        while nxt < len(items) or in_flight:
            while nxt < len(items) and len(in_flight) < cap:
                ref = remote.remote(fn, items[nxt])
                index[ref] = nxt
                in_flight.append(ref)
                nxt += 1
            done, in_flight = ray.wait(in_flight, num_returns=1)
            for ref in done:
                results[index.pop(ref)] = ray.get(ref)
                tick(1)
        return results
    finally:
        if started_here:
            ray.shutdown()
