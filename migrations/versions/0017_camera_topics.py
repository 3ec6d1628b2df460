"""dataset_configs.camera_topics: which camera topics are scored

Null (the default) scores every topic with an image schema; an empty list scores none.

Revision ID: 0017
Revises: 0016
Create Date: 2026-12-15 22:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0017'
down_revision = '0016'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('dataset_configs') as batch:
        batch.add_column(sa.Column('camera_topics', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('dataset_configs') as batch:
        batch.drop_column('camera_topics')
