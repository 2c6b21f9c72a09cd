"""sensor service."""
