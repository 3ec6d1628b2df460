"""stored, versioned mixture weight sets

`weight_sets`: (name, version) -> group_by, weights {group: w}, source, notes, provenance of
learned sets; a manifest of strategy=weights records the version it used.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-15 20:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from service.db.types import UTCDateTime

revision = '0012'
down_revision = '0011'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'weight_sets',
        sa.Column('name', sa.String(length=200), nullable=False),
        sa.Column('version', sa.Integer(), nullable=False),
        sa.Column('group_by', sa.String(length=200), nullable=False),
        sa.Column('weights', sa.JSON(), nullable=False),
        sa.Column('source', sa.Text(), nullable=False),
        sa.Column('notes', sa.Text(), nullable=False),
        sa.Column('provenance', sa.JSON(), nullable=True),
        sa.Column('created_by', sa.String(length=16), nullable=False),
        sa.Column('created_at', UTCDateTime(), nullable=False),
        sa.PrimaryKeyConstraint('name', 'version', name=op.f('pk_weight_sets')),
    )


def downgrade() -> None:
    op.drop_table('weight_sets')
