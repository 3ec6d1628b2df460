"""stored mix manifests

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13 21:51:03.649387
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('mixes',
    sa.Column('id', sa.String(length=64), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('n', sa.Integer(), nullable=False),
    sa.Column('body', sa.LargeBinary(), nullable=False),
    sa.Column('created_by', sa.String(length=16), nullable=True),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_mixes'))
    )


def downgrade() -> None:
    op.drop_table('mixes')
