"""an index on (dataset, scored_at, id)

A dataset's most recently scored episode (its dimension names, for manifests and reports) is
one step down this index instead of a scan of the dataset.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-15 21:00:00
"""

from __future__ import annotations

from alembic import op

revision = '0014'
down_revision = '0013'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index(
        'ix_episodes_dataset_scored_at', 'episodes', ['dataset', 'scored_at', 'id']
    )


def downgrade() -> None:
    op.drop_index('ix_episodes_dataset_scored_at', table_name='episodes')
