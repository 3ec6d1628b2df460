"""episode_signatures.levels: each action dimension's mean and spread over the episode
(float64, little-endian), beside the trajectory hash. The hash sees only the shape of the
standardised motion; scripted reaches to different targets share it, and the levels tell
them apart (service/episodes/neardup.py). NULL for signatures stored before.

Revision ID: 0025
Revises: 0024
Create Date: 2026-12-24 15:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0025'
down_revision = '0024'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column('episode_signatures', sa.Column('levels', sa.LargeBinary(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('episode_signatures') as batch:
        batch.drop_column('levels')
