"""rtlib library_db package."""
