"""rtlib offline package."""
