"""change counters

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-13 22:00:39.253417
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('counters',
    sa.Column('name', sa.String(length=50), nullable=False),
    sa.Column('value', sa.BigInteger(), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_counters'))
    )
    op.execute("INSERT INTO counters (name, value) VALUES ('eligibility', 0)")


def downgrade() -> None:
    op.drop_table('counters')
