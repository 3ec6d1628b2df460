"""exports: stored manifests written as LeRobot or robomimic datasets

One row per (manifest, options): the export job's state and progress, and when done the
sha256 and size of its tar in the blob store and the report of what was written.

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-15 21:30:00
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from service.db.types import UTCDateTime

revision = '0016'
down_revision = '0015'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'exports',
        sa.Column('id', sa.String(length=64), primary_key=True),
        sa.Column(
            'mix_id', sa.String(length=64), sa.ForeignKey('mixes.id', ondelete='CASCADE'),
            nullable=False,
        ),
        sa.Column('format', sa.String(length=32), nullable=False),
        sa.Column('options', sa.JSON(), nullable=False),
        sa.Column('state', sa.String(length=16), nullable=False),
        sa.Column('job_id', sa.Integer(), nullable=True),
        sa.Column('done', sa.Integer(), nullable=False),
        sa.Column('total', sa.Integer(), nullable=False),
        sa.Column('sha256', sa.String(length=64), nullable=True),
        sa.Column('size_bytes', sa.BigInteger(), nullable=True),
        sa.Column('report', sa.JSON(), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.Column('created_by', sa.String(length=16), nullable=False),
        sa.Column('created_at', UTCDateTime(), nullable=False),
        sa.Column('finished_at', UTCDateTime(), nullable=True),
    )
    op.create_index('ix_exports_mix_id', 'exports', ['mix_id'])


def downgrade() -> None:
    op.drop_index('ix_exports_mix_id', table_name='exports')
    op.drop_table('exports')
