"""object sightings: the geometric step's view of each object per session (issue 4)

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-14 11:40:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0007'
down_revision: str | None = '0006'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('object_sightings',
    sa.Column('session_id', sa.String(length=32), nullable=False),
    sa.Column('object_number', sa.Integer(), nullable=False),
    sa.Column('site_id', sa.String(length=63), nullable=False),
    sa.Column('seq', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=24), nullable=False),
    sa.Column('box', sa.JSON(), nullable=False),
    sa.Column('points', sa.Integer(), nullable=False),
    sa.Column('view_count', sa.Integer(), nullable=False),
    sa.Column('views', sa.LargeBinary(), nullable=True),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_object_sightings_session_id_sessions'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['site_id'], ['sites.id'], name=op.f('fk_object_sightings_site_id_sites'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('session_id', 'object_number', name=op.f('pk_object_sightings'))
    )
    with op.batch_alter_table('object_sightings', schema=None) as batch_op:
        batch_op.create_index('ix_object_sightings_site_seq', ['site_id', 'seq'], unique=False)


def downgrade() -> None:
    with op.batch_alter_table('object_sightings', schema=None) as batch_op:
        batch_op.drop_index('ix_object_sightings_site_seq')
    op.drop_table('object_sightings')
