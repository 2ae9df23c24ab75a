"""Client library for the terrain extension service (placeholder, filled in by the clients issue)."""
