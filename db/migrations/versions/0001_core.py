"""Core store: stations, sensors, points, calibrations, products, CMM, offsets, keys.

Revision ID: 0001_core
Revises: 
Create Date: 2026-12-12 16:16:10.361680
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0001_core'
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('api_keys',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('prefix', sa.String(length=16), nullable=False),
    sa.Column('key_hash', sa.String(length=64), nullable=False),
    sa.Column('role', sa.String(length=20), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('revoked_at', sa.DateTime(timezone=True), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_api_keys')),
    sa.UniqueConstraint('key_hash', name=op.f('uq_api_keys_key_hash'))
    )
    op.create_table('stations',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('config', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_stations')),
    sa.UniqueConstraint('name', name=op.f('uq_stations_name'))
    )
    op.create_table('calibration_sessions',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_calibration_sessions_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_calibration_sessions'))
    )
    op.create_table('offset_sets',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('product_ids', sa.JSON(), nullable=False),
    sa.Column('note', sa.Text(), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_offset_sets_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_offset_sets'))
    )
    op.create_table('sensors',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_sensors_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_sensors')),
    sa.UniqueConstraint('station_id', 'name', name=op.f('uq_sensors_station_id_name'))
    )
    op.create_table('activation_events',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('subject', sa.String(length=20), nullable=False),
    sa.Column('action', sa.String(length=20), nullable=False),
    sa.Column('sensor_id', sa.Integer(), nullable=True),
    sa.Column('activated_id', sa.Integer(), nullable=False),
    sa.Column('previous_id', sa.Integer(), nullable=True),
    sa.Column('who', sa.String(length=100), nullable=False),
    sa.Column('why', sa.Text(), nullable=False),
    sa.Column('at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id'], name=op.f('fk_activation_events_sensor_id_sensors')),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_activation_events_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_activation_events'))
    )
    op.create_table('active_offset_sets',
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('offset_set_id', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['offset_set_id'], ['offset_sets.id'], name=op.f('fk_active_offset_sets_offset_set_id_offset_sets')),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_active_offset_sets_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('station_id', name=op.f('pk_active_offset_sets'))
    )
    op.create_table('calibrations',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('sensor_id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=True),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('T', sa.JSON(), nullable=False),
    sa.Column('inputs', sa.JSON(), nullable=False),
    sa.Column('result', sa.JSON(), nullable=False),
    sa.Column('residuals', sa.JSON(), nullable=False),
    sa.Column('residual_rms', sa.Float(), nullable=True),
    sa.Column('warnings', sa.JSON(), nullable=False),
    sa.Column('created_by', sa.String(length=100), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id'], name=op.f('fk_calibrations_sensor_id_sensors')),
    sa.ForeignKeyConstraint(['session_id'], ['calibration_sessions.id'], name=op.f('fk_calibrations_session_id_calibration_sessions')),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_calibrations_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_calibrations'))
    )
    with op.batch_alter_table('calibrations', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_calibrations_sensor_id'), ['sensor_id'], unique=False)

    op.create_table('feature_points',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('name', sa.String(length=100), nullable=False),
    sa.Column('ordinal', sa.Integer(), nullable=False),
    sa.Column('sensor_id', sa.Integer(), nullable=False),
    sa.Column('nominal_x', sa.Float(), nullable=False),
    sa.Column('nominal_y', sa.Float(), nullable=False),
    sa.Column('nominal_z', sa.Float(), nullable=False),
    sa.Column('tol_x', sa.Float(), nullable=False),
    sa.Column('tol_y', sa.Float(), nullable=False),
    sa.Column('tol_z', sa.Float(), nullable=False),
    sa.Column('rps_role', sa.String(length=1), nullable=True),
    sa.Column('robot_pose', sa.JSON(), nullable=True),
    sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id'], name=op.f('fk_feature_points_sensor_id_sensors')),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_feature_points_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_feature_points')),
    sa.UniqueConstraint('station_id', 'name', name=op.f('uq_feature_points_station_id_name'))
    )
    op.create_table('products',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('station_id', sa.Integer(), nullable=False),
    sa.Column('serial', sa.String(length=100), nullable=False),
    sa.Column('cycle', sa.Integer(), nullable=False),
    sa.Column('measured_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('received_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('ok', sa.Boolean(), nullable=False),
    sa.Column('T_work_base', sa.JSON(), nullable=False),
    sa.Column('rps_residuals', sa.JSON(), nullable=False),
    sa.Column('calibration_ids', sa.JSON(), nullable=False),
    sa.Column('offset_set_id', sa.Integer(), nullable=True),
    sa.Column('raw', sa.JSON(), nullable=False),
    sa.Column('request_hash', sa.String(length=64), nullable=False),
    sa.ForeignKeyConstraint(['offset_set_id'], ['offset_sets.id'], name=op.f('fk_products_offset_set_id_offset_sets')),
    sa.ForeignKeyConstraint(['station_id'], ['stations.id'], name=op.f('fk_products_station_id_stations'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_products')),
    sa.UniqueConstraint('station_id', 'serial', 'cycle', name=op.f('uq_products_station_id_serial_cycle'))
    )
    with op.batch_alter_table('products', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_products_serial'), ['serial'], unique=False)
        batch_op.create_index('ix_products_station_measured', ['station_id', 'measured_at'], unique=False)

    op.create_table('session_inputs',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=20), nullable=False),
    sa.Column('sensor_id', sa.Integer(), nullable=True),
    sa.Column('body', sa.JSON(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id'], name=op.f('fk_session_inputs_sensor_id_sensors')),
    sa.ForeignKeyConstraint(['session_id'], ['calibration_sessions.id'], name=op.f('fk_session_inputs_session_id_calibration_sessions'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_session_inputs'))
    )
    with op.batch_alter_table('session_inputs', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_session_inputs_session_id'), ['session_id'], unique=False)

    op.create_table('active_calibrations',
    sa.Column('sensor_id', sa.Integer(), nullable=False),
    sa.Column('calibration_id', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['calibration_id'], ['calibrations.id'], name=op.f('fk_active_calibrations_calibration_id_calibrations')),
    sa.ForeignKeyConstraint(['sensor_id'], ['sensors.id'], name=op.f('fk_active_calibrations_sensor_id_sensors'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('sensor_id', name=op.f('pk_active_calibrations'))
    )
    op.create_table('cmm_results',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('product_id', sa.Integer(), nullable=False),
    sa.Column('point_id', sa.Integer(), nullable=False),
    sa.Column('x', sa.Float(), nullable=False),
    sa.Column('y', sa.Float(), nullable=False),
    sa.Column('z', sa.Float(), nullable=False),
    sa.Column('source', sa.String(length=200), nullable=False),
    sa.Column('imported_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['point_id'], ['feature_points.id'], name=op.f('fk_cmm_results_point_id_feature_points')),
    sa.ForeignKeyConstraint(['product_id'], ['products.id'], name=op.f('fk_cmm_results_product_id_products'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_cmm_results')),
    sa.UniqueConstraint('product_id', 'point_id', name=op.f('uq_cmm_results_product_id_point_id'))
    )
    with op.batch_alter_table('cmm_results', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_cmm_results_point_id'), ['point_id'], unique=False)

    op.create_table('idempotency_records',
    sa.Column('key', sa.String(length=200), nullable=False),
    sa.Column('request_hash', sa.String(length=64), nullable=False),
    sa.Column('product_id', sa.Integer(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['product_id'], ['products.id'], name=op.f('fk_idempotency_records_product_id_products'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('key', name=op.f('pk_idempotency_records'))
    )
    op.create_table('offset_values',
    sa.Column('offset_set_id', sa.Integer(), nullable=False),
    sa.Column('point_id', sa.Integer(), nullable=False),
    sa.Column('dx', sa.Float(), nullable=False),
    sa.Column('dy', sa.Float(), nullable=False),
    sa.Column('dz', sa.Float(), nullable=False),
    sa.ForeignKeyConstraint(['offset_set_id'], ['offset_sets.id'], name=op.f('fk_offset_values_offset_set_id_offset_sets'), ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['point_id'], ['feature_points.id'], name=op.f('fk_offset_values_point_id_feature_points')),
    sa.PrimaryKeyConstraint('offset_set_id', 'point_id', name=op.f('pk_offset_values'))
    )
    op.create_table('point_measurements',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('product_id', sa.Integer(), nullable=False),
    sa.Column('point_id', sa.Integer(), nullable=False),
    sa.Column('measured_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('calibration_id', sa.Integer(), nullable=False),
    sa.Column('raw_x', sa.Float(), nullable=False),
    sa.Column('raw_y', sa.Float(), nullable=False),
    sa.Column('raw_z', sa.Float(), nullable=False),
    sa.Column('base_x', sa.Float(), nullable=False),
    sa.Column('base_y', sa.Float(), nullable=False),
    sa.Column('base_z', sa.Float(), nullable=False),
    sa.Column('work_x', sa.Float(), nullable=False),
    sa.Column('work_y', sa.Float(), nullable=False),
    sa.Column('work_z', sa.Float(), nullable=False),
    sa.Column('comp_x', sa.Float(), nullable=False),
    sa.Column('comp_y', sa.Float(), nullable=False),
    sa.Column('comp_z', sa.Float(), nullable=False),
    sa.Column('dev_x', sa.Float(), nullable=False),
    sa.Column('dev_y', sa.Float(), nullable=False),
    sa.Column('dev_z', sa.Float(), nullable=False),
    sa.Column('ok', sa.Boolean(), nullable=False),
    sa.ForeignKeyConstraint(['calibration_id'], ['calibrations.id'], name=op.f('fk_point_measurements_calibration_id_calibrations')),
    sa.ForeignKeyConstraint(['point_id'], ['feature_points.id'], name=op.f('fk_point_measurements_point_id_feature_points')),
    sa.ForeignKeyConstraint(['product_id'], ['products.id'], name=op.f('fk_point_measurements_product_id_products'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_point_measurements')),
    sa.UniqueConstraint('product_id', 'point_id', name=op.f('uq_point_measurements_product_id_point_id'))
    )
    with op.batch_alter_table('point_measurements', schema=None) as batch_op:
        batch_op.create_index('ix_point_measurements_point_measured', ['point_id', 'measured_at'], unique=False)



def downgrade() -> None:
    with op.batch_alter_table('point_measurements', schema=None) as batch_op:
        batch_op.drop_index('ix_point_measurements_point_measured')

    op.drop_table('point_measurements')
    op.drop_table('offset_values')
    op.drop_table('idempotency_records')
    with op.batch_alter_table('cmm_results', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_cmm_results_point_id'))

    op.drop_table('cmm_results')
    op.drop_table('active_calibrations')
    with op.batch_alter_table('session_inputs', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_session_inputs_session_id'))

    op.drop_table('session_inputs')
    with op.batch_alter_table('products', schema=None) as batch_op:
        batch_op.drop_index('ix_products_station_measured')
        batch_op.drop_index(batch_op.f('ix_products_serial'))

    op.drop_table('products')
    op.drop_table('feature_points')
    with op.batch_alter_table('calibrations', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_calibrations_sensor_id'))

    op.drop_table('calibrations')
    op.drop_table('active_offset_sets')
    op.drop_table('activation_events')
    op.drop_table('sensors')
    op.drop_table('offset_sets')
    op.drop_table('calibration_sessions')
    op.drop_table('stations')
    op.drop_table('api_keys')
