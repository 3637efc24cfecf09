"""evidence: each object's best observation per session (for snapshots)

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15 09:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0004'
down_revision: str | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('object_evidence',
    sa.Column('session_id', sa.String(length=32), nullable=False),
    sa.Column('object_number', sa.Integer(), nullable=False),
    sa.Column('site_id', sa.String(length=63), nullable=False),
    sa.Column('seq', sa.Integer(), nullable=False),
    sa.Column('frame_idx', sa.Integer(), nullable=False),
    sa.Column('confidence', sa.Float(), nullable=False),
    sa.Column('u_min', sa.Float(), nullable=True),
    sa.Column('v_min', sa.Float(), nullable=True),
    sa.Column('u_max', sa.Float(), nullable=True),
    sa.Column('v_max', sa.Float(), nullable=True),
    sa.Column('rgb', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_object_evidence_session_id_sessions'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['site_id'], ['sites.id'], name=op.f('fk_object_evidence_site_id_sites'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('session_id', 'object_number', name=op.f('pk_object_evidence'))
    )
    with op.batch_alter_table('object_evidence', schema=None) as batch_op:
        batch_op.create_index('ix_object_evidence_site_object', ['site_id', 'object_number', 'seq'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('object_evidence', schema=None) as batch_op:
        batch_op.drop_index('ix_object_evidence_site_object')

    op.drop_table('object_evidence')
