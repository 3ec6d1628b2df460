"""decoding info, every metadata record, label locations

`episodes.decoding`: which fields became which dimensions when the episode was last scored.
`episodes.metadata_records`: every MCAP Metadata record of the file, not only `episode`.
`dataset_configs.labels`: where a dataset's recorder writes task, success, embodiment and
robot id (a record and key), applied at upload and on rescore.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-15 17:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0010'
down_revision = '0009'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('episodes', sa.Column('decoding', sa.JSON(), nullable=True))
    op.add_column('episodes', sa.Column('metadata_records', sa.JSON(), nullable=True))
    op.add_column('dataset_configs', sa.Column('labels', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('dataset_configs') as batch:
        batch.drop_column('labels')
    with op.batch_alter_table('episodes') as batch:
        batch.drop_column('metadata_records')
        batch.drop_column('decoding')
