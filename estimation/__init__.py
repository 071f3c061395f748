"""Target estimation: models of the target and the sensors, the EIF, the EKF, metrics."""
from estimation.eif import ExtendedInformationFilter, InformationEstimate
from estimation.ekf import ExtendedKalmanFilter, MomentEstimate
from estimation.innovations import MeasurementStatus
from estimation.metrics import (gaussian_entropy, gaussian_entropy_from_information, nees,
                                position_error, position_rmse)
from estimation.sensors import SENSOR_KINDS, SensorModel
from estimation.target_model import TargetModel

__all__ = [
    "ExtendedInformationFilter", "InformationEstimate", "ExtendedKalmanFilter", "MomentEstimate",
    "MeasurementStatus", "gaussian_entropy", "gaussian_entropy_from_information", "nees",
    "position_error", "position_rmse", "SENSOR_KINDS", "SensorModel", "TargetModel",
]
