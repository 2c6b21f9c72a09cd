"""Simulated operator: the hand anchor that pulls the FMU arm through the hand spring-damper."""
