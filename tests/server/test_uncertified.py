"""A not_certified trajectory is stored but not served unless the server is told to serve it."""

import numpy as np
from sqlalchemy import update

from library_db import init_db, make_engine
from library_db.engine import writer_session
from library_db.models import Trajectory
from server.registry import Registry
from server.settings import Settings
from server_helpers import tensor_grid, write_library


def _library(tmp_path):
    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    ids, _, _ = write_library(engine, "syn", tensor_grid(2, 3))
    with writer_session(engine) as s, s.begin():
        s.execute(update(Trajectory).where(Trajectory.id == ids[4]).values(status="not_certified"))
    return engine, ids


def test_not_certified_rows_are_left_out_by_default(tmp_path):
    engine, ids = _library(tmp_path)
    default, asked = Registry(engine), Registry(engine, serve_uncertified=True)
    default.refresh(), asked.refresh()
    assert default.get("syn").n_trajectories == 8 and asked.get("syn").n_trajectories == 9
    served = set(default.get("syn").index.ids.tolist())
    assert ids[4] not in served and served == set(ids) - {ids[4]}
    full = asked.get("syn").index
    x = np.asarray(full.x0[full.ids.tolist().index(ids[4])])
    assert default.get("syn").index.query(x, method="nearest").ids[0] != ids[4]  # its own state: a neighbour instead
    assert asked.get("syn").index.query(x, method="nearest").ids[0] == ids[4]
    engine.dispose()


def test_the_setting_reaches_the_app(tmp_path):
    from fastapi.testclient import TestClient

    from server.app import create_app

    engine, ids = _library(tmp_path)
    for flag, n in ((False, 8), (True, 9)):
        app = create_app(Settings(db=str(tmp_path / "lib.sqlite"), reload_interval_s=0, serve_uncertified=flag))
        with TestClient(app) as client:
            assert client.get("/libraries/syn").json()["n_trajectories"] == n
    engine.dispose()


def test_a_library_of_only_not_certified_rows_says_why_it_is_not_served(tmp_path):
    from fastapi.testclient import TestClient

    from server.app import create_app

    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    write_library(engine, "uncert", tensor_grid(2, 2))
    with writer_session(engine) as s, s.begin():
        s.execute(update(Trajectory).values(status="not_certified"))
    default = Registry(engine)
    default.refresh()
    assert default.get("uncert").index is None and default.get("uncert").n_unserved == 4
    for flag in (False, True):
        app = create_app(Settings(db=str(tmp_path / "lib.sqlite"), reload_interval_s=0, serve_uncertified=flag))
        with TestClient(app) as client:
            r = client.post("/libraries/uncert/query", json={"state": [0.0, 0.0]})
            if flag:
                assert r.status_code == 200
            else:
                assert r.status_code == 404
                assert r.json()["detail"].startswith("name: library 'uncert' has no served trajectories: its 4 usable "
                                                     "ones are not_certified")
                assert "--serve-uncertified" in r.json()["detail"]
    engine.dispose()
