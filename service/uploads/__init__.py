"""Resumable uploads over the tus 1.0 protocol (`/uploads`), for robots on flaky networks.

A finished upload enters the same pipeline as `POST /episodes` (hash, framing check, blob,
rows), so it hashes the same and deduplicates the same.
"""
