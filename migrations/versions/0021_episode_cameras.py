"""episodes.cameras: how many cameras the last scoring found (NULL: scored before cameras were
counted), read by the mixing index with the episode's row for the camera_missing rule

Revision ID: 0021
Revises: 0020
Create Date: 2026-12-17 15:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0021'
down_revision = '0020'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('episodes', sa.Column('cameras', sa.SmallInteger(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('episodes') as batch:
        batch.drop_column('cameras')
