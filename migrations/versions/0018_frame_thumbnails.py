"""frame_thumbnails: camera frames served as thumbnails, cached in the blob store

Revision ID: 0018
Revises: 0017
Create Date: 2026-12-15 22:00:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0018'
down_revision = '0017'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'frame_thumbnails',
        sa.Column(
            'episode_id', sa.String(length=32),
            sa.ForeignKey('episodes.id', ondelete='CASCADE'), primary_key=True,
        ),
        sa.Column('topic', sa.String(length=500), primary_key=True),
        sa.Column('tenth', sa.BigInteger(), primary_key=True),
        sa.Column('width', sa.Integer(), primary_key=True),
        sa.Column('frame_ns', sa.BigInteger(), nullable=False),
        sa.Column('sha256', sa.String(length=64), nullable=False),
    )
    op.create_index('ix_frame_thumbnails_sha256', 'frame_thumbnails', ['sha256'])


def downgrade() -> None:
    op.drop_index('ix_frame_thumbnails_sha256', table_name='frame_thumbnails')
    op.drop_table('frame_thumbnails')
