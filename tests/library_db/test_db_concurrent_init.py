"""Several processes creating the schema of one new database at once (SQLite and PostgreSQL)."""

import os
import subprocess
import sys
import time

from sqlalchemy import inspect

from library_db import make_engine
from library_db.migrate import current_revision, head_revision

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
INIT_AT = """
import sys, time
from library_db import init_db, make_engine
eng = make_engine(sys.argv[1])
time.sleep(max(0.0, float(sys.argv[2]) - time.time()))  # all processes start together
init_db(eng)
"""


def test_concurrent_init_db_creates_the_schema_once(engine_url):
    at = time.time() + 4  # after every process has imported SQLAlchemy and alembic
    env = dict(os.environ, PYTHONPATH=REPO)
    procs = [subprocess.Popen([sys.executable, "-c", INIT_AT, engine_url, str(at)], env=env, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], "\n".join(errors)
    eng = make_engine(engine_url)
    assert current_revision(eng) == head_revision()
    assert {"libraries", "trajectories", "jobs"} <= set(inspect(eng).get_table_names())
    eng.dispose()
