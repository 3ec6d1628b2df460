"""episode_signature_bands: the near-duplicate index

Revision ID: 0019
Revises: 0018
Create Date: 2026-12-15 22:40:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0019'
down_revision = '0018'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'episode_signature_bands',
        sa.Column(
            'episode_id', sa.String(length=32),
            sa.ForeignKey('episodes.id', ondelete='CASCADE'), primary_key=True,
        ),
        sa.Column('band', sa.Integer(), primary_key=True),
        sa.Column('key', sa.Integer(), nullable=False),
    )
    op.create_index('ix_signature_bands_band_key', 'episode_signature_bands', ['band', 'key'])


def downgrade() -> None:
    op.drop_index('ix_signature_bands_band_key', table_name='episode_signature_bands')
    op.drop_table('episode_signature_bands')
