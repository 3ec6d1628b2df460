"""Persistence: ORM tables (one place), engine construction, migrations."""
