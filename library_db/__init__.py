"""rtlib library database: schema, engine, array codec, read and write API.

Light on purpose (no CasADi): the server imports this package. Typical use::

    from library_db import make_engine, init_db, load_library
    engine = init_db(make_engine("library.sqlite"))
    lib = load_library(engine, "toy2d-demo")
"""

from library_db.engine import make_engine, writer_session
from library_db.migrate import init_db
from library_db.read import (
    LibraryData,
    LibrarySummary,
    NotFound,
    TrajectoryRecord,
    change_token,
    get_trajectory,
    library_revision,
    list_libraries,
    load_library,
    max_trajectory_id,
)

__all__ = [
    "make_engine",
    "writer_session",
    "init_db",
    "LibraryData",
    "LibrarySummary",
    "NotFound",
    "TrajectoryRecord",
    "change_token",
    "get_trajectory",
    "library_revision",
    "list_libraries",
    "load_library",
    "max_trajectory_id",
]
