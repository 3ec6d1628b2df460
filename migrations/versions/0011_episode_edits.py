"""episode edits and deletions with their audit trail; a stored manifest's edit revision

`episode_edits`: every change of an episode's labels (dataset, task, success, embodiment,
robot id, operator) and every deletion: who, when, why, the previous and the new value.
`mixes.edit_seq`: the newest edit when the manifest was stored.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-15 19:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from service.db.types import UTCDateTime

revision = '0011'
down_revision = '0010'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'episode_edits',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('episode_id', sa.String(length=32), nullable=False),
        sa.Column('dataset', sa.String(length=200), nullable=False),
        sa.Column('field', sa.String(length=32), nullable=False),
        sa.Column('previous', sa.JSON(), nullable=True),
        sa.Column('value', sa.JSON(), nullable=True),
        sa.Column('note', sa.Text(), nullable=False),
        sa.Column('editor', sa.String(length=16), nullable=False),
        sa.Column('change_seq', sa.BigInteger(), nullable=False),
        sa.Column('created_at', UTCDateTime(), nullable=False),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_episode_edits')),
    )
    op.create_index('ix_episode_edits_episode_id_id', 'episode_edits', ['episode_id', 'id'])
    op.create_index('ix_episode_edits_dataset_id', 'episode_edits', ['dataset', 'id'])
    op.create_index('ix_episode_edits_change_seq', 'episode_edits', ['change_seq'])
    op.add_column(
        'mixes', sa.Column('edit_seq', sa.BigInteger(), server_default='0', nullable=False)
    )


def downgrade() -> None:
    with op.batch_alter_table('mixes') as batch:
        batch.drop_column('edit_seq')
    op.drop_index('ix_episode_edits_change_seq', table_name='episode_edits')
    op.drop_index('ix_episode_edits_dataset_id', table_name='episode_edits')
    op.drop_index('ix_episode_edits_episode_id_id', table_name='episode_edits')
    op.drop_table('episode_edits')
