"""Fixtures shared by every test directory (the PostgreSQL cluster lives in pg.py)."""

from pg import pg_cluster, pg_url  # noqa: F401  (fixtures, registered by import)
