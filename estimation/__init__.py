"""Target estimation: models of the target and the sensors, the EIF, the EKF, metrics."""
from .eif import ExtendedInformationFilter, InformationEstimate
from .ekf import ExtendedKalmanFilter, MomentEstimate
from .innovations import MeasurementStatus
from .metrics import (gaussian_entropy, gaussian_entropy_from_information, nees,
                                position_error, position_rmse)
from .sensors import SENSOR_KINDS, SensorModel
from .target_model import TargetModel

__all__ = [
    "ExtendedInformationFilter", "InformationEstimate", "ExtendedKalmanFilter", "MomentEstimate",
    "MeasurementStatus", "gaussian_entropy", "gaussian_entropy_from_information", "nees",
    "position_error", "position_rmse", "SENSOR_KINDS", "SensorModel", "TargetModel",
]
