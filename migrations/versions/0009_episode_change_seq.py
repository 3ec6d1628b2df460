"""episode change sequence

Every write that can change an episode's eligibility stamps it with the eligibility generation
it bumped to, so the mixing index reads only what changed since it last looked. The database
also gets a random token, so an index file saved from one database is never read for another.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-14 00:40:00
"""

from __future__ import annotations

import secrets

import sqlalchemy as sa
from alembic import op

revision = '0009'
down_revision = '0008'
branch_labels = None
depends_on = None


def upgrade() -> None:
    # A plain ADD COLUMN with a constant default: no table rewrite on SQLite or PostgreSQL.
    op.add_column(
        'episodes', sa.Column('change_seq', sa.BigInteger(), nullable=False, server_default='0')
    )
    op.create_index('ix_episodes_change_seq', 'episodes', ['change_seq'])
    counters = sa.table('counters', sa.column('name', sa.String), sa.column('value', sa.BigInteger))
    op.bulk_insert(counters, [{'name': 'database_token', 'value': secrets.randbits(62) + 1}])


def downgrade() -> None:
    op.execute("DELETE FROM counters WHERE name = 'database_token'")
    op.drop_index('ix_episodes_change_seq', table_name='episodes')
    with op.batch_alter_table('episodes') as batch:
        batch.drop_column('change_seq')
