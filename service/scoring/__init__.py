"""Scorers: pure functions from a decoded episode to metrics, registered by name and version."""
