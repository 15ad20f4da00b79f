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
    user's cache; worker processes inherit it. A directory set by the caller is kept.
    Under pytest-xdist the workers share one directory beside their own temporary roots,
    as the processes of one serial session do (the cache renames complete files into place)."""
    if "RTLIB_CACHE_DIR" not in os.environ:
        if os.environ.get("PYTEST_XDIST_WORKER"):
            shared = tmp_path_factory.getbasetemp().parent / "build-cache"
            shared.mkdir(exist_ok=True)
            os.environ["RTLIB_CACHE_DIR"] = str(shared)
        else:
            os.environ["RTLIB_CACHE_DIR"] = str(tmp_path_factory.mktemp("build-cache"))
    yield


def pytest_collection_modifyitems(config, items):
    """With pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``), the tests that use
    a module- or class-scoped fixture of their own module run on one worker, one after the
    other, so that fixture is built once as in a serial run (``xdist_group`` = the module);
    and the tests marked ``slow`` are handed out first, so that none of them starts last."""
    if hasattr(config, "workerinput"):  # an xdist worker: its order is the order tests are sent in
        items.sort(key=lambda item: item.get_closest_marker("slow") is None)
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None or item.get_closest_marker("xdist_group"):
            continue
        module = item.nodeid.split("::")[0]
        shared = any(d.scope in ("module", "class") and d.baseid.split("::")[0] == module
                     for defs in info.name2fixturedefs.values() for d in defs)
        if shared:
            item.add_marker(pytest.mark.xdist_group(module))
