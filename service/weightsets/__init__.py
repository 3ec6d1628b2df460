"""Stored mixture weight sets: versioned, used by `strategy=weights`, and learned from the
stored streams by a CPU proxy (service/weightsets/learn.py)."""
