"""Fixtures shared by every test directory (the PostgreSQL cluster lives in pg.py)."""

import os

import pytest

from clients.threads import default_blas_threads
from pg import pg_cluster, pg_url  # noqa: F401  (fixtures, registered by import)

# The test process builds solvers as a library worker does: one BLAS thread (the
# entry points do the same; a value the caller set is kept).
default_blas_threads()


@pytest.fixture(scope="session", autouse=True)
def _session_build_cache(tmp_path_factory):
    """Solver builds (offline.buildcache) go to a directory of this test session, not the
    user's cache; worker processes inherit it. A directory set by the caller is kept."""
    if "RTLIB_CACHE_DIR" not in os.environ:
        os.environ["RTLIB_CACHE_DIR"] = str(tmp_path_factory.mktemp("build-cache"))
    yield
