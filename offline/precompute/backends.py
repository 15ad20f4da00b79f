"""Where tasks run: a local process pool or dask.distributed.

A backend has ``slots`` (how many solves run at once), ``submit(fn, *args)`` returning a
future, ``wait(futures, timeout)`` returning the finished ones, and ``close()``.

Every solver process starts with :data:`offline.precompute.worker.SOLVER_ENV` for the
variables the user has not set:

* local pool: the forkserver is started with it in its environment, so every worker it
  forks has it before anything loads CasADi's BLAS, and the pool initializer sets it
  again in case the forkserver was already running (it also ends a worker whose
  coordinator has died, :func:`~offline.precompute.worker.start_pool_worker`);
* Dask ``LocalCluster``: passed to the nannies as the workers' environment;
* a Dask scheduler address: the workers belong to the user, so :func:`solve_task` sets
  it before its first build. A worker process that had already built an IPOPT solver
  keeps the BLAS threads it started then; start such workers with the variable set.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

from offline.precompute.settings import PrecomputeSettings
from offline.precompute.worker import SOLVER_ENV, start_pool_worker
from offline.problem import SpecError

#: Modules the forkserver imports once, so forked workers start with them loaded.
PRELOAD = ["offline.precompute.worker", "offline.solvers", "offline.systems"]


def _unset_solver_env() -> dict[str, str]:
    """The part of :data:`SOLVER_ENV` the user has not set in this process."""
    return {k: v for k, v in SOLVER_ENV.items() if k not in os.environ}


@contextmanager
def _solver_env_while_starting():
    """Set the unset part of :data:`SOLVER_ENV` while child processes start, then remove it."""
    added = _unset_solver_env()
    os.environ.update(added)
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


class LocalBackend:
    """``concurrent.futures.ProcessPoolExecutor`` (forkserver on Linux: clean, fast workers)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.slots = workers
        if sys.platform.startswith("linux"):
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(PRELOAD)
            from multiprocessing import forkserver

            with _solver_env_while_starting():
                forkserver.ensure_running()
        else:  # pragma: no cover - spawned workers inherit the environment at start
            ctx = mp.get_context("spawn")
        coordinator = os.getpid()
        self._new_pool = lambda: ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=start_pool_worker,
                                                     initargs=(coordinator,))
        self.pool = self._new_pool()

    def submit(self, fn, *args):
        """Submit to the pool; a pool broken by a dead worker is replaced first (its pending
        futures already carry the error)."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            return self.pool.submit(fn, *args)
        except BrokenProcessPool:
            self.pool.shutdown(wait=False, cancel_futures=True)
            self.pool = self._new_pool()
            return self.pool.submit(fn, *args)

    def wait(self, futures, timeout: float):
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(futures, timeout=timeout, return_when=FIRST_COMPLETED).done

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """dask.distributed: a ``LocalCluster`` of single-threaded worker processes, or ``scheduler``."""

    def __init__(self, workers: int, scheduler: str | None) -> None:
        from dask.distributed import Client, LocalCluster

        self.cluster = None
        self.slots = workers
        if scheduler:
            self.client = Client(scheduler)
            # keep every thread of a real cluster busy, whatever --workers says
            self.slots = max(workers, sum(self.client.nthreads().values()))
        else:
            self.cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None, env=_unset_solver_env()
            )
            self.client = Client(self.cluster)

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait(self, futures, timeout: float):
        from dask.distributed import wait

        try:
            return wait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            return set()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_backend(settings: PrecomputeSettings):
    """The backend ``settings.backend`` names; a scheduler address only goes with Dask."""
    if settings.backend == "dask":
        return DaskBackend(settings.workers, settings.scheduler)
    if settings.scheduler:
        raise SpecError("scheduler: only used with --backend dask")
    return LocalBackend(settings.workers)


__all__ = ["PRELOAD", "LocalBackend", "DaskBackend", "make_backend"]
