"""rig: bench software for a gyro-free IMU of three spinning discs, one accelerometer each."""

__version__ = "0.1.0"
