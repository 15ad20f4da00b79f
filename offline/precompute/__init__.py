"""Parallel, resumable precompute of a trajectory library.

One coordinator, many workers: :mod:`~offline.precompute.coordinator` owns the database
and the queue, :mod:`~offline.precompute.backends` runs tasks in a local process pool or
on dask.distributed, :mod:`~offline.precompute.worker` is what runs in a worker process
(build the solver once, solve many points), :mod:`~offline.precompute.neighbours` picks
warm starts, :mod:`~offline.precompute.rows` turns results into stored points and
:mod:`~offline.precompute.runfile` reads a run file and flags.
"""

from offline.precompute.coordinator import run_precompute
from offline.precompute.settings import PrecomputeReport, PrecomputeSettings

__all__ = ["PrecomputeSettings", "PrecomputeReport", "run_precompute"]
