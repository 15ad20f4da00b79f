"""A library's distance scale (``state_scale``): recorded, migrated, and used by the index."""

import sqlite3

import numpy as np
import pytest

from library_db import init_db, load_library, make_engine
from library_db.migrate import current_revision, downgrade, upgrade
from library_db.precompute_api import LibraryMeta, open_library
from library_db.write import ConfigMismatch


def _meta(scale=None):
    return LibraryMeta(system="toy2d", solver="nominal", horizon=1.0, state_names=("x1", "x2"), control_names=("u",),
                       domain_low=np.array([-1.0, -3.0]), domain_high=np.array([1.0, 3.0]), state_scale=scale)


def test_default_scale_is_the_half_widths_and_a_given_one_is_kept(tmp_path):
    eng = init_db(make_engine(tmp_path / "a.sqlite"))
    open_library(eng, "a", {"problem": {}}, _meta(), np.zeros((1, 2)))
    open_library(eng, "b", {"problem": {}}, _meta([0.5, 0.25]), np.zeros((1, 2)))
    assert load_library(eng, "a").state_scale.tolist() == [1.0, 3.0]
    assert load_library(eng, "b").state_scale.tolist() == [0.5, 0.25]
    with pytest.raises(ConfigMismatch, match="state_scale: stored"):
        open_library(eng, "b", {"problem": {}}, _meta([1.0, 1.0]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="state_scale: expected 2 finite values"):
        open_library(eng, "c", {"problem": {}}, _meta([1.0, 0.0]), np.zeros((1, 2)))
    eng.dispose()


def test_migration_fills_half_widths_and_downgrades(tmp_path):
    path = tmp_path / "m.sqlite"
    eng = make_engine(path)
    upgrade(eng, "0002")
    con = sqlite3.connect(path)
    con.execute(
        "INSERT INTO libraries (id, name, system, variant, solver, config_json, config_hash, horizon, n_models, state_names, "
        "control_names, disturbance_names, theta_names, domain_low, domain_high, revision, created_at, updated_at, code_version, "
        "nodes, intervals, u_lb, u_ub) VALUES (1, 'old', 's', 'single', 'none', '{}', 'h', 1.0, 1, '[\"x\", \"v\"]', '[\"u\"]', "
        "'[]', '[]', '[-0.1, -2]', '[0.1, 2]', 0, '2026-01-01', '2026-01-01', '', 3, 1, '[]', '[]')")
    con.commit()
    con.close()
    init_db(eng)
    assert current_revision(eng) == "0003"
    np.testing.assert_allclose(load_library(eng, "old").state_scale, [0.1, 2.0])
    downgrade(eng, "0002")
    con = sqlite3.connect(path)
    assert "state_scale" not in {r[1] for r in con.execute("PRAGMA table_info(libraries)")}
    con.close()
    eng.dispose()


def test_index_measures_distances_in_the_library_scale():
    from server.index import LibraryIndex
    from server.options import LibraryInfo

    x0 = np.array([[3.0, 3.0], [1.0, 0.0], [0.0, 0.5]])
    n, N = 3, 3
    args = dict(ids=[1, 2, 3], x0=x0, t=np.linspace(0, 1, N), u=np.zeros((n, N, 1)), x=np.zeros((n, N, 2)))
    base = dict(name="s", domain_low=(-2.0, -2.0), domain_high=(2.0, 2.0), state_names=("a", "b"), control_names=("u",))
    plain = LibraryIndex.build(info=LibraryInfo(**base), **args)
    scaled = LibraryIndex.build(info=LibraryInfo(**base, state_scale=(1.0, 0.1)), **args)
    q = np.array([0.4, 0.2])
    # equal half-widths: (0, 0.5) is nearer; with b in units of 0.1 its 0.3 in b outweighs, (1, 0) is nearer
    assert plain.query(q, method="nearest").ids[0] == 3
    r = scaled.query(q, method="nearest")
    assert r.ids[0] == 2 and r.distance[0] == pytest.approx(np.hypot(0.6, 2.0))
