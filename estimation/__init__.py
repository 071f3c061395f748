"""Target estimation: models of the target and the sensors, the EIF, the EKF, metrics."""
from uavtrack.estimation.eif import ExtendedInformationFilter, InformationEstimate
from uavtrack.estimation.ekf import ExtendedKalmanFilter, MomentEstimate
from uavtrack.estimation.innovations import MeasurementStatus
from uavtrack.estimation.metrics import (gaussian_entropy, gaussian_entropy_from_information, nees,
                                position_error, position_rmse)
from uavtrack.estimation.sensors import SENSOR_KINDS, SensorModel
from uavtrack.estimation.target_model import TargetModel

__all__ = [
    "ExtendedInformationFilter", "InformationEstimate", "ExtendedKalmanFilter", "MomentEstimate",
    "MeasurementStatus", "gaussian_entropy", "gaussian_entropy_from_information", "nees",
    "position_error", "position_rmse", "SENSOR_KINDS", "SensorModel", "TargetModel",
]
