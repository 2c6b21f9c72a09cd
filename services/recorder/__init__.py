"""Recorder service: every topic of the robot into one MCAP file per run."""
