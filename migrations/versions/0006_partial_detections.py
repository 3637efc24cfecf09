"""partial detections: a lifted box that is not a measurement of the whole object (issue 3)

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16 10:00:00.000000
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0006'
down_revision: str | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('detections') as batch_op:
        batch_op.add_column(sa.Column('partial', sa.Boolean(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('detections') as batch_op:
        batch_op.drop_column('partial')
