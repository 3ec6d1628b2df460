"""resumable uploads

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-13 23:13:07.840402
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

import service.db.types

revision = '0008'
down_revision = '0007'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('resumable_uploads',
    sa.Column('id', sa.String(length=32), nullable=False),
    sa.Column('api_key_id', sa.String(length=16), nullable=False),
    sa.Column('length', sa.BigInteger(), nullable=False),
    sa.Column('received', sa.BigInteger(), nullable=False),
    sa.Column('meta', sa.JSON(), nullable=False),
    sa.Column('created_at', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('expires_at', service.db.types.UTCDateTime(), nullable=False),
    sa.Column('episode_id', sa.String(length=32), nullable=True),
    sa.Column('error', sa.Text(), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_resumable_uploads'))
    )
    with op.batch_alter_table('resumable_uploads', schema=None) as batch_op:
        batch_op.create_index('ix_resumable_uploads_expires_at', ['expires_at'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('resumable_uploads', schema=None) as batch_op:
        batch_op.drop_index('ix_resumable_uploads_expires_at')

    op.drop_table('resumable_uploads')
