"""rtlib offline package."""

import os

# IPOPT factorises with MUMPS, which calls the OpenBLAS shipped inside CasADi. That
# OpenBLAS starts one thread per core when IPOPT first loads (it reads this variable
# then, so setting it here, before any solve, is enough). rtlib's factorisations are
# small, and its parallelism is one solve per worker process: extra BLAS threads only
# compete with the other workers. Two biped3 MCP solvers running side by side on 2 cores
# took 2.6x the wall time per solve with the default (benchmarks/bench_blas_threads.py).
# A value the user has set is kept. numpy reads the same variable, so its OpenBLAS gets
# one thread too when rtlib is imported first.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
