import pytest

from library_db import init_db, make_engine


@pytest.fixture(params=["sqlite", "postgresql"])
def engine(request, tmp_path):
    url = tmp_path / "lib.sqlite" if request.param == "sqlite" else request.getfixturevalue("pg_url")
    eng = init_db(make_engine(url))
    yield eng
    eng.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def engine_url(request, tmp_path):
    """A new, empty database: a SQLite path or a PostgreSQL URL."""
    return str(tmp_path / "new.sqlite") if request.param == "sqlite" else request.getfixturevalue("pg_url")
