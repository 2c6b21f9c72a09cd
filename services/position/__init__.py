"""position service."""
