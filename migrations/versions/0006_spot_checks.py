"""spot checks

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-13 22:08:56.212804
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('spot_checks',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('dataset', sa.String(length=200), nullable=False),
    sa.Column('fraction', sa.Float(), nullable=False),
    sa.Column('seed', sa.Integer(), nullable=False),
    sa.Column('episode_ids', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.String(length=16), nullable=False),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_spot_checks'))
    )


def downgrade() -> None:
    op.drop_table('spot_checks')
