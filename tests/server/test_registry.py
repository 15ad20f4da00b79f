"""Hot reload swaps whole snapshots: concurrent readers only ever see complete indexes."""

import threading

import numpy as np

from library_db import init_db, make_engine
from server.index import IndexOptions
from server.registry import Registry
from server_helpers import add_rows, linear_family, tensor_grid, write_library


def test_readers_never_see_a_half_built_index(tmp_path):
    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    _, plan, t = write_library(engine, "syn", tensor_grid(2, 3))
    _, K, _ = linear_family(2, 1, 7, 0)
    registry = Registry(engine, options=IndexOptions(default_method="idw"))
    assert registry.refresh() and not registry.refresh()  # second poll: nothing changed
    stop = threading.Event()
    problems, seen = [], set()

    def reader():
        rng = np.random.default_rng(0)
        while not stop.is_set():
            entry = registry.get("syn")  # one snapshot per "request"
            index = entry.index
            try:
                r = index.query(rng.uniform(-1.5, 1.5, 2), k=min(4, index.n_trajectories))
                if entry.n_trajectories != index.n_trajectories or index.x0.shape[0] != index.u.shape[0]:
                    problems.append("entry and index disagree")
                if not all(index.position(i) is not None for i in r.ids):
                    problems.append("neighbour id not in its own index")
                seen.add(index.n_trajectories)
            except Exception as exc:  # pragma: no cover - the assertion below reports it
                problems.append(repr(exc))

    threads = [threading.Thread(target=reader) for _ in range(2)]
    for th in threads:
        th.start()
    rng = np.random.default_rng(1)
    for batch in range(10):
        add_rows(engine, "syn", rng.uniform(-1.5, 1.5, (5, 2)), t, K, plan, start=100 + 10 * batch)
        assert registry.refresh()
    stop.set()
    for th in threads:
        th.join()
    assert not problems, problems[:3]
    assert registry.get("syn").n_trajectories == 9 + 50
    assert len(seen) > 1  # the readers really ran across swaps
    engine.dispose()


def test_a_library_that_fails_to_load_keeps_its_previous_index(tmp_path):
    from sqlalchemy import update

    from library_db.engine import writer_session
    from library_db.models import Trajectory

    engine = init_db(make_engine(tmp_path / "lib.sqlite"))
    ids, plan, t = write_library(engine, "syn", tensor_grid(2, 3))
    registry = Registry(engine)
    registry.refresh()
    before = registry.get("syn")
    _, K, _ = linear_family(2, 1, 7, 0)
    (bad,) = add_rows(engine, "syn", [[0.1, 0.1]], t, K, plan, start=50)
    with writer_session(engine) as s, s.begin():  # corrupt the new row's blob
        s.execute(update(Trajectory).where(Trajectory.id == bad).values(u=b"\x00" * 3))
    registry.refresh()
    assert registry.get("syn") is before
    assert "syn" in registry.errors and "u" in registry.errors["syn"]
    with writer_session(engine) as s, s.begin():  # repaired: the next poll retries and succeeds
        s.execute(update(Trajectory).where(Trajectory.id == bad).values(status="failed"))
    assert registry.refresh()
    assert registry.get("syn") is not before and not registry.errors
    engine.dispose()
