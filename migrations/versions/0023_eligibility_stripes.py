"""PostgreSQL: the eligibility counter as 16 rows (service/db/generation.py), so concurrent
uploads, claims and finishes stop queueing on one row's lock; and the expression indexes that
find a row's stamps (`change_seq % 16`, `change_seq`). SQLite keeps its one row.

Every row starts above every stamp written so far, each at its own residue, so no stamp from
before the split is taken for one of a row's. Building the two indexes holds writes to their
tables while it runs (about 10 s per 10^7 episodes).

Revision ID: 0023
Revises: 0022
Create Date: 2026-12-18 00:00:00
"""

from __future__ import annotations

from alembic import op

revision = '0023'
down_revision = '0022'
branch_labels = None
depends_on = None

STRIPES = 16  # service/db/generation.py STRIPES


def upgrade() -> None:
    if op.get_bind().dialect.name != 'postgresql':
        return
    op.execute(
        "INSERT INTO counters (name, value) VALUES ('eligibility', 0) ON CONFLICT (name) DO NOTHING"
    )
    op.execute(
        f"INSERT INTO counters (name, value) SELECT 'eligibility.' || k, 0 "
        f"FROM generate_series(1, {STRIPES - 1}) AS k ON CONFLICT (name) DO NOTHING"
    )
    op.execute(
        f"UPDATE counters SET value = (base.value / {STRIPES} + 1) * {STRIPES} + "
        "coalesce(nullif(split_part(counters.name, '.', 2), '')::bigint, 0) "
        "FROM (SELECT max(value) AS value FROM counters WHERE name LIKE 'eligibility%') AS base "
        "WHERE counters.name LIKE 'eligibility%'"
    )
    op.execute(
        f"CREATE INDEX ix_episodes_change_stripe ON episodes ((change_seq % {STRIPES}), change_seq)"
    )
    op.execute(
        "CREATE INDEX ix_episode_edits_change_stripe "
        f"ON episode_edits ((change_seq % {STRIPES}), change_seq)"
    )


def downgrade() -> None:
    if op.get_bind().dialect.name != 'postgresql':
        return
    op.execute("DROP INDEX ix_episode_edits_change_stripe")
    op.execute("DROP INDEX ix_episodes_change_stripe")
    # One row again, above every stamp any of the sixteen handed out.
    op.execute(
        "UPDATE counters SET value = (SELECT max(value) FROM counters "
        "WHERE name LIKE 'eligibility%') WHERE name = 'eligibility'"
    )
    op.execute("DELETE FROM counters WHERE name LIKE 'eligibility.%'")
