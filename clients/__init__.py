"""rtlib clients package."""
