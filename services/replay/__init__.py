"""Replay service: plays a taught or offline joint trajectory through the position controller."""
