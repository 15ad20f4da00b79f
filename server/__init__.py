"""rtlib server package."""
