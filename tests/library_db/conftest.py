import pytest

from library_db import init_db, make_engine


@pytest.fixture
def engine(tmp_path):
    eng = init_db(make_engine(tmp_path / "lib.sqlite"))
    yield eng
    eng.dispose()
