"""event retention: an index on events.created_at and the pruned-through counter

Events older than the retention window (WINNOW_EVENT_RETENTION_SECONDS, _COUNT) are removed;
`counters.events_pruned_through` says up to which id, so a client resuming from before it gets
a clear 410 instead of a silent gap.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-15 21:30:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0015'
down_revision = '0014'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index('ix_events_created_at', 'events', ['created_at'])
    counters = sa.table('counters', sa.column('name', sa.String), sa.column('value', sa.BigInteger))
    op.bulk_insert(counters, [{'name': 'events_pruned_through', 'value': 0}])


def downgrade() -> None:
    op.execute("DELETE FROM counters WHERE name = 'events_pruned_through'")
    op.drop_index('ix_events_created_at', table_name='events')
