"""The server on a library built by the real precompute (toy2d, 3×3 grid, nominal solver).

Checks against the optimiser itself: a query at a stored x₀ returns that trajectory's u
exactly, and blending two stored neighbours beats the nearest plan at their midpoint,
measured against a fresh solve there.
"""

import numpy as np
import pytest
from fastapi.testclient import TestClient

pytestmark = pytest.mark.slow

NODES = 20  # with much fewer nodes the solve from (0, 1.5) is under-resolved (large re-simulation defect)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    from offline.precompute import PrecomputeSettings, run_precompute
    from offline.solvers import make_solver
    from offline.systems import get_system

    db = tmp_path_factory.mktemp("real") / "toy2d.sqlite"
    spec = get_system("toy2d").spec("single", nodes=NODES)
    solver = make_solver("nominal", certify=False)
    report = run_precompute(spec, solver, PrecomputeSettings(name="toy", db=str(db), grid="tensor:3", workers=1, sensitivity=True), progress=False)
    assert report.failed == 0
    return db, spec, solver


@pytest.fixture(scope="module")
def client(library):
    from server.app import create_app
    from server.settings import Settings

    db, _, _ = library
    with TestClient(create_app(Settings(db=str(db), reload_interval_s=0))) as c:
        yield c


def test_listing_describes_the_real_library(client, library):
    _, spec, _ = library
    d = client.get("/libraries/toy").json()
    assert d["system"] == "toy2d" and d["n_trajectories"] == 9 and d["has_sensitivity"]
    assert d["horizon"] == spec.horizon and d["state_names"] == ["x1", "x2"]
    assert d["config"]["problem"]["nodes"] == NODES


def test_query_at_every_stored_state_returns_its_u_exactly(client, library):
    from library_db import get_trajectory, load_library, make_engine

    db, _, _ = library
    engine = make_engine(db)
    data = load_library(engine, "toy")
    for tid, x0 in zip(data.ids.tolist(), data.x0):
        rec = get_trajectory(engine, "toy", tid)
        for method in ("nearest", "idw", "tangent"):
            body = client.post("/libraries/toy/query", json={"state": x0.tolist(), "method": method}).json()
            assert body["neighbors"][0]["id"] == tid and body["neighbors"][0]["distance"] == 0.0
            assert body["plan"]["u"] == rec.u.tolist()
            assert body["u"] == rec.u[0].tolist()
    engine.dispose()


def test_blending_beats_nearest_at_midpoints(client, library):
    """At the midpoint of every pair of adjacent grid points (12 pairs), compare each
    method's plan with a fresh solve there; RMS error over the plan, averaged over pairs.

    Neither blend is better at every single midpoint (the optimal u saturates and is
    strongly nonlinear in x₀ at this spacing), so the assertions are on the average.
    """
    from offline.systems import build_problem

    _, spec, solver = library
    built = solver.build(build_problem(spec))
    g = (-1.5, 0.0, 1.5)
    points = [np.array([a, b]) for a in g for b in g]
    pairs = [(p, q) for i, p in enumerate(points) for q in points[i + 1 :] if np.isclose(np.abs(p - q).sum(), 1.5)]
    assert len(pairs) == 12
    errors = {m: [] for m in ("nearest", "idw", "tangent")}
    for p, q in pairs:
        mid = (p + q) / 2
        fresh = built.solve(mid)
        assert fresh.success, fresh.message
        for method in errors:
            body = client.post("/libraries/toy/query", json={"state": mid.tolist(), "method": method, "k": 2}).json()
            assert sorted(round(n_["distance"], 12) for n_ in body["neighbors"]) == [0.5, 0.5]
            diff = np.asarray(body["plan"]["u"]) - fresh.u
            errors[method].append(float(np.sqrt(np.mean(diff**2))))
    means = {m: float(np.mean(v)) for m, v in errors.items()}
    print("mean RMS |u − u_fresh| over 12 midpoints:", means)
    assert means["idw"] < means["nearest"]
    assert means["tangent"] < means["idw"]
