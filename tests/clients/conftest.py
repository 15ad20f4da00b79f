"""Fixtures: a real (small) toy2d library built by the real precompute, served by the real server."""

from __future__ import annotations

import pytest

from clients.sim.library import build_library
from clients.sim.serverproc import ServerProcess

NOMINAL_LIB = "toy2d-nominal-test"


@pytest.fixture(scope="session")
def nominal_library_db(tmp_path_factory):
    """A 3×3 toy2d library (nominal solver, 8 nodes): seconds to build, real rows."""
    db = tmp_path_factory.mktemp("lib") / "nominal.db"
    report = build_library(db, NOMINAL_LIB, solver="nominal", solver_options={"certify": False},
                           problem={"nodes": 8}, grid="tensor:3", workers=1, progress=False)
    assert report.grid_points == 9
    return db


@pytest.fixture(scope="session")
def nominal_server(nominal_library_db, tmp_path_factory):
    log = tmp_path_factory.mktemp("srv") / "server.log"
    with ServerProcess(nominal_library_db, log=log, settings={"reload_interval_s": 0}) as srv:
        yield srv
