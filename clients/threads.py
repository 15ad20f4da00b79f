"""The BLAS thread count of processes that run solvers.

IPOPT factorises with MUMPS, which calls the OpenBLAS shipped inside CasADi; that OpenBLAS
reads ``OPENBLAS_NUM_THREADS`` once, when IPOPT is first loaded, and otherwise starts one
thread per core. rtlib's factorisations are small and its parallelism is one solve per
process, so extra BLAS threads only compete with the other solves.
"""

from __future__ import annotations

import os


def default_blas_threads() -> None:
    """Set ``OPENBLAS_NUM_THREADS=1`` unless the user has set it (their value is kept).

    Call before the first solver of the process is built: the ``rtlib`` entry point does,
    and so do the harness's places that build online solvers
    (:class:`clients.sim.controllers.OnlineRHC`, the worst-case solve of the runner).
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
