"""Fuzzy supervisor service: dexterity and joint-zone damping (paper section 3)."""
