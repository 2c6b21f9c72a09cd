"""Pieces shared by every service: configuration loading and the robot model."""
