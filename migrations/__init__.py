"""Alembic migrations: the only way Winnow's schema is created or changed."""
