"""Alembic migration scripts of the library database (run through library_db.migrate)."""
