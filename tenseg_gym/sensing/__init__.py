"""Sensing: sensors, the sampled system the estimators see (it owns the maps between
node positions and the state x), noisy rollouts, body frames, the rigid-motion-invariant
shape of a state and the named estimators built for a tensegrity system."""

from .anchors import ContactAnchorSystem
from .contact import ContactSensor
from .estimation import DESIGN_MARGIN, EstimationPlant, build_estimator, measurement_bound
from .frames import best_rotation, body_frame_state
from .inertial import Accelerometer, Gyroscope
from .ranging import RangeSensor, default_anchors
from .rollout import Rollout, process_forces, rollout
from .sensors import (
    SENSOR_NAMES,
    SENSORS,
    CableLengthSensor,
    NodeDistanceSensor,
    NodePositionSensor,
    Sensor,
    make_sensor,
)
from .shape import node_pairs, rotation_directions, sees_rotation, shape_map, shape_nees
from .suite import SensorSuite, imu_contact_suite, imu_suite, imu_uwb_suite
from .system import TensegritySystem

__all__ = [
    "Accelerometer",
    "ContactAnchorSystem",
    "ContactSensor",
    "Gyroscope",
    "RangeSensor",
    "SensorSuite",
    "default_anchors",
    "imu_contact_suite",
    "imu_suite",
    "imu_uwb_suite",
    "DESIGN_MARGIN",
    "EstimationPlant",
    "SENSOR_NAMES",
    "SENSORS",
    "CableLengthSensor",
    "NodeDistanceSensor",
    "NodePositionSensor",
    "Rollout",
    "Sensor",
    "TensegritySystem",
    "best_rotation",
    "body_frame_state",
    "build_estimator",
    "make_sensor",
    "measurement_bound",
    "node_pairs",
    "process_forces",
    "rollout",
    "rotation_directions",
    "sees_rotation",
    "shape_map",
    "shape_nees",
]
