"""Estimation: per-disc demodulation, two-disc fusion, gyro-free rates."""

from .demod import four_point, least_squares, unwrap
from .online import Estimates, OnlineEstimator

__all__ = ["Estimates", "OnlineEstimator", "four_point", "least_squares", "unwrap"]
