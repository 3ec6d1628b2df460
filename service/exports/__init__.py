"""Exports: a stored manifest written as a LeRobot or robomimic dataset (docs/exports.md)."""
